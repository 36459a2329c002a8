"""docker-compose.yml's `replicas` profile and its proxy configuration agree with each other and
with the single service (scripts/replicas_check.sh runs them in containers; docs/DEPLOY.md)."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]


def _compose() -> dict:
    return yaml.safe_load((REPO / "docker-compose.yml").read_text())


def test_a_replica_is_the_service_without_its_port_in_one_session():
    services = _compose()["services"]
    one, replica = services["cadret"], services["cadret-replica"]
    assert replica["profiles"] == ["replicas"] and "ports" not in replica and one["ports"]
    for key in set(one) | set(replica):
        if key in ("ports", "profiles", "environment"):
            continue
        assert replica.get(key) == one.get(key), key
    env = dict(one["environment"])
    changed = {k: v for k, v in replica["environment"].items() if env.get(k) != v}
    assert set(changed) == {"CADRET_PROCESSES", "CADRET_SERVE_SESSION"}
    assert set(replica["environment"]) == set(env) | {"CADRET_SERVE_SESSION"}
    assert replica["volumes"] == one["volumes"]  # one store, followed by every replica


def test_the_proxy_routes_to_the_replicas_ready_endpoint_with_its_mounted_config():
    proxy = _compose()["services"]["proxy"]
    assert proxy["profiles"] == ["replicas"]
    assert "cadret-replica" in proxy["depends_on"]
    source, target, mode = proxy["volumes"][0].split(":")
    cfg_path = REPO / source
    assert cfg_path.is_file() and target == "/usr/local/etc/haproxy/haproxy.cfg" and mode == "ro"
    cfg = cfg_path.read_text()
    backend = cfg[cfg.index("backend cadret"):]
    # every address of the replicas' service name, on the port the service listens on
    port = _compose()["services"]["cadret"]["environment"]["CADRET_PORT"]
    assert re.search(rf"server-template \w+ \d+ cadret-replica:{port}\b", backend)
    assert "option httpchk GET /health/ready" in backend and "http-check expect status 200" in backend
    assert re.search(r"default-server .*\bcheck\b.*\bresolvers compose\b", backend)
    assert "parse-resolv-conf" in cfg  # the compose network's DNS, not a fixed address
    published = proxy["ports"][0].rsplit(":", 1)[-1]
    assert re.search(rf"bind :{published}\b", cfg)
    assert "/proxy/health" in cfg and "/proxy/health" in " ".join(proxy["healthcheck"]["test"])
    # the local image's Dockerfile starts HAProxy on the very path compose mounts the file at
    dockerfile = (REPO / "deploy" / "haproxy" / "Dockerfile").read_text()
    assert target in dockerfile
