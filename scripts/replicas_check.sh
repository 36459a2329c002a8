#!/usr/bin/env bash
# Runs docker-compose.yml's `replicas` profile with podman-compose and checks it end to end:
#   1. the images: cadret from this tree (scripts/container_check.sh's build) and the proxy,
#      HAProxy from Debian's package (deploy/haproxy/Dockerfile)
#   2. REPLICAS replicas on one fresh volume, then the proxy; waits until the proxy answers
#      /health/ready and every replica is ready
#   3. a burst of POST /retrieve through the proxy: every answer 200, and the proxy's log shows
#      that every replica served some
#   4. an admin rebuild sent through the proxy (to whichever replica it picks): every replica
#      serves the new version within the follow interval, and a burst names only it
#   5. one more replica (`up --scale`): the proxy finds it by DNS and sends it requests once
#      it is ready; a burst during its start answers 200 throughout
#   6. one replica stopped during a burst: every request still answers 200
#   7. cleanup (`down -v`; the images stay)
# and prints the timings of every step.
#
# Needs root, podman and podman-compose >= 1.1 (profiles, --scale: `pip install podman-compose`;
# Debian bookworm's 1.0.3 has neither). The service runs on a small generated database
# (DB_COUNT models) so that the first start takes a minute, not ten.
#
# Environment (all optional):
#   COMPOSE        podman-compose command               (podman-compose)
#   IMAGE          cadret image                         (localhost/cadret:latest)
#   PROXY_IMAGE    proxy image                          (localhost/cadret-haproxy:bookworm)
#   BASE_IMAGE     base of both images                  (localhost/cadret-base:bookworm)
#   REPLICAS       replicas at the start                (2)
#   DB_COUNT       models of the generated database     (200)
#   PORT           host port of the proxy               (18080)
#   READY_TIMEOUT  seconds to wait for readiness        (600)
#   KEEP           1: leave the project running          (0)
#   SKIP_BUILD     1: use the existing IMAGE             (0)
set -euo pipefail

repo="$(cd "$(dirname "$0")/.." && pwd)"
COMPOSE="${COMPOSE:-podman-compose}"
IMAGE="${IMAGE:-localhost/cadret:latest}"
PROXY_IMAGE="${PROXY_IMAGE:-localhost/cadret-haproxy:bookworm}"
BASE_IMAGE="${BASE_IMAGE:-localhost/cadret-base:bookworm}"
REPLICAS="${REPLICAS:-2}"
DB_COUNT="${DB_COUNT:-200}"
PORT="${PORT:-18080}"
READY_TIMEOUT="${READY_TIMEOUT:-600}"
KEEP="${KEEP:-0}"
SKIP_BUILD="${SKIP_BUILD:-0}"
FOLLOW_S=2
project="cadret-replicas-$$"
work="$(mktemp -d /tmp/cadret-replicas.XXXXXX)"
CHECK_NAME=replicas_check
# shellcheck source=scripts/check_lib.sh
source "$repo/scripts/check_lib.sh"
on_fail() { proxy_log | tail -20; }


# runc + cgroupfs + no default ulimits, as scripts/container_check.sh: what works without systemd
cat > "$work/containers.conf" <<'CONF'
[containers]
default_ulimits = []
[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
CONF
export CONTAINERS_CONF="$work/containers.conf"
read -r -a compose_cmd <<< "$COMPOSE"
command -v -- "${compose_cmd[0]}" >/dev/null || fail "'${compose_cmd[0]}' not found (pip install podman-compose)"

token="check-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
# what the check changes in the compose file: local images, a small database, a short follow
# interval, nothing else (the admin token and the index type pass through from the shell, as
# the compose file reads them)
cat > "$work/override.yml" <<YML
services:
  cadret-replica:
    image: $IMAGE
    environment:
      CADRET_DEFAULT_DB_COUNT: "$DB_COUNT"
      CADRET_FOLLOW_INTERVAL_S: "$FOLLOW_S"
  proxy:
    image: $PROXY_IMAGE
YML
dc=("${compose_cmd[@]}" -p "$project" -f "$repo/docker-compose.yml" -f "$work/override.yml" --profile replicas)
export CADRET_PROXY_PUBLISH="127.0.0.1:$PORT" CADRET_ADMIN_TOKEN="$token" CADRET_INDEX_TYPE=flat

cleanup() {
    if [[ $KEEP == 1 ]]; then log "KEEP=1: project $project left running"; return; fi
    "${dc[@]}" down -v -t 30 >/dev/null 2>&1 || true
    # `down` removes only the replicas the compose file counts (1): the scaled ones, the
    # project's network and volume go here
    local left
    left="$(podman ps -aq --filter "label=io.podman.compose.project=$project")"
    if [[ -n $left ]]; then podman rm -f -t 30 $left >/dev/null 2>&1 || true; fi
    podman volume rm -f "${project}_cadret-data" >/dev/null 2>&1 || true
    podman network rm -f "${project}_default" >/dev/null 2>&1 || true
    rm -rf "$work"
}
trap cleanup EXIT

replicas() { podman ps --filter "label=io.podman.compose.project=$project" \
                        --filter "label=com.docker.compose.service=cadret-replica" --format '{{.Names}}' | sort; }
proxy_name() { podman ps --filter "label=io.podman.compose.project=$project" \
                          --filter "label=com.docker.compose.service=proxy" --format '{{.Names}}'; }
proxy_log() { local p; p="$(proxy_name 2>/dev/null)"; [[ -n $p ]] && podman logs "$p" 2>&1 || true; }
# GET a path of one replica from inside its container (replicas publish no port)
replica_get() { podman exec "$1" python -c "import sys, urllib.request as u; print(u.urlopen('http://127.0.0.1:8000$2', timeout=4).read().decode())"; }
replica_version() { replica_get "$1" /index 2>/dev/null | python3 -c "import json, sys; print(json.load(sys.stdin)['version'])" 2>/dev/null || true; }
wait_replicas_ready() {  # $1: expected count
    local deadline=$(( $(date +%s) + READY_TIMEOUT )) names n
    while :; do
        names="$(replicas)"; n=0
        for r in $names; do replica_get "$r" /health/ready >/dev/null 2>&1 && n=$((n + 1)); done
        [[ $n -ge $1 ]] && return 0
        [[ $(date +%s) -lt $deadline ]] || fail "$n of $1 replicas ready after ${READY_TIMEOUT} s"
        sleep 2
    done
}
# requests per replica, from the proxy's request log lines (health-check lines left out)
served_by() { proxy_log | grep 'POST /retrieve' | grep -o 'cadret/replica[0-9]*' | sort | uniq -c; }

# ------------------------------------------------------------------ 1. images
t0=$(now)
if [[ $SKIP_BUILD != 1 ]]; then
    log "building $IMAGE from this tree (scripts/container_check.sh, SKIP_SERVICE=1; cached layers)"
    IMAGE="$IMAGE" BASE_IMAGE="$BASE_IMAGE" SKIP_SERVICE=1 bash "$repo/scripts/container_check.sh" > "$work/build.log" 2>&1 \
        || { tail -30 "$work/build.log"; fail "image build"; }
fi
podman build --format docker --network host --build-arg "BASE_IMAGE=$BASE_IMAGE" -t "$PROXY_IMAGE" \
    "$repo/deploy/haproxy" >/dev/null
podman run --rm --network none -v "$repo/deploy/haproxy/haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro" \
    "$PROXY_IMAGE" haproxy -c -f /usr/local/etc/haproxy/haproxy.cfg >/dev/null \
    || fail "haproxy -c rejects deploy/haproxy/haproxy.cfg"
record "images (proxy built, config valid)" "$(since "$t0")"

# ------------------------------------------------------------------ 2. replicas, then the proxy
t0=$(now)
"${dc[@]}" up -d --no-build --scale "cadret-replica=$REPLICAS" cadret-replica >/dev/null
wait_replicas_ready "$REPLICAS"
record "$REPLICAS replicas ready (first start, $DB_COUNT CADs)" "$(since "$t0")"
t0=$(now)
"${dc[@]}" up -d --no-build --no-deps proxy >/dev/null
python3 "$repo/scripts/container_probe.py" wait --port "$PORT" --timeout 120 --stall 120 \
    || fail "the proxy does not answer /health/ready"
record "proxy ready" "$(since "$t0")"
mapfile -t names < <(replicas)
first="$(replica_version "${names[0]}")"
for r in "${names[@]}"; do
    [[ "$(replica_version "$r")" == "$first" ]] || fail "replica $r serves another version than ${names[0]}"
done
log "replicas ${names[*]} serve version $first"

# ------------------------------------------------------------------ 3. spread
python3 "$repo/scripts/container_probe.py" burst --port "$PORT" --requests 60 --threads 4 --version "$first" \
    || fail "burst through the proxy"
spread="$(served_by)"; log "requests per replica (proxy log):"; echo "$spread"
[[ $(echo "$spread" | grep -c replica) -ge $REPLICAS ]] || fail "not every replica served requests"

# ------------------------------------------------------------------ 4. rebuild through the proxy
t0=$(now)
code="$(curl -s -o "$work/job.json" -w '%{http_code}' -X POST "http://127.0.0.1:$PORT/index/rebuild" \
    -H "Authorization: Bearer $token" -H 'Content-Type: application/json' -d '{"index_type": "hnsw"}')"
[[ $code == 202 ]] || fail "POST /index/rebuild through the proxy: $code $(cat "$work/job.json")"
deadline=$(( $(date +%s) + READY_TIMEOUT ))
while :; do
    moved=0
    for r in "${names[@]}"; do v="$(replica_version "$r")"; [[ -n $v && $v != "$first" ]] && moved=$((moved + 1)); done
    [[ $moved -eq ${#names[@]} ]] && break
    [[ $(date +%s) -lt $deadline ]] || fail "$moved of ${#names[@]} replicas serve the rebuilt version"
    sleep 1
done
second="$(replica_version "${names[0]}")"
for r in "${names[@]}"; do [[ "$(replica_version "$r")" == "$second" ]] || fail "replicas disagree after the rebuild"; done
record "rebuild via the proxy, every replica on it" "$(since "$t0")"
python3 "$repo/scripts/container_probe.py" burst --port "$PORT" --requests 40 --threads 4 --version "$second" \
    || fail "burst after the rebuild"

# ------------------------------------------------------------------ 5. scale up during a burst
t0=$(now)
python3 "$repo/scripts/container_probe.py" burst --port "$PORT" --requests 400 --threads 2 > "$work/scale_burst.txt" &
burst_pid=$!
"${dc[@]}" up -d --no-build --no-deps --scale "cadret-replica=$((REPLICAS + 1))" cadret-replica >/dev/null
wait_replicas_ready "$((REPLICAS + 1))"
record "one more replica ready (warm start)" "$(since "$t0")"
wait "$burst_pid" || { cat "$work/scale_burst.txt"; fail "requests failed while a replica started"; }
cat "$work/scale_burst.txt"
mapfile -t names < <(replicas)
newest="$(comm -13 <(printf '%s\n' "${names[@]:0:$REPLICAS}" | sort) <(printf '%s\n' "${names[@]}" | sort) | tail -1)"
[[ "$(replica_version "${names[-1]}")" == "$second" ]] || fail "the new replica does not serve the live version"
before="$(served_by | wc -l)"
sleep 3  # one DNS hold period and a health check
python3 "$repo/scripts/container_probe.py" burst --port "$PORT" --requests 90 --threads 4 --version "$second" \
    || fail "burst after scaling"
spread="$(served_by)"; log "requests per replica (proxy log):"; echo "$spread"
[[ $(echo "$spread" | grep -c replica) -ge $((REPLICAS + 1)) ]] || fail "the new replica got no request (had $before)"

# ------------------------------------------------------------------ 6. a replica stops during a burst
python3 "$repo/scripts/container_probe.py" burst --port "$PORT" --requests 800 --threads 4 > "$work/stop_burst.txt" &
burst_pid=$!
sleep 1
t0=$(now)
podman stop -t 30 "${names[0]}" >/dev/null
record "replica ${names[0]} stopped (SIGTERM, drain)" "$(since "$t0")"
still_running=0; kill -0 "$burst_pid" 2>/dev/null && still_running=1
wait "$burst_pid" || { cat "$work/stop_burst.txt"; fail "requests failed while a replica stopped"; }
cat "$work/stop_burst.txt"
[[ $still_running == 1 ]] || log "note: the burst ended before the replica was stopped (a fast host)"

log "all checks passed"
printf '%s\n' "${timings[@]}"
