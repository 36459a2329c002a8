# cadret retrieval service. On a normal Docker host:
#   docker compose up --build -d        # first start: database + index, a few minutes
#   curl -fsS localhost:8000/health/ready
# Settings: every CADRET_* variable below; see docs/DEPLOY.md for the full list.

# the service's settings, shared by `cadret` and `cadret-replica` (YAML anchors rather than
# `extends`, which podman-compose does not merge)
x-cadret: &cadret
  build:
    context: .
    args:
      # the Dockerfile's default; scripts/build_base_image.sh builds
      # localhost/cadret-base:bookworm from Debian packages where no registry is reachable
      BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}
  image: ${CADRET_IMAGE:-cadret:latest}
  restart: unless-stopped
  environment: &cadret-env
    # fixed by the image's layout (the volume and the shipped checkpoint)
    CADRET_HOST: 0.0.0.0
    CADRET_PORT: "8000"
    CADRET_CACHE_DIR: /var/lib/cadret
    CADRET_CHECKPOINT: ${CADRET_CHECKPOINT:-/opt/cadret/checkpoints/default}
    # pin the thread pools to the CPUs given to the container (see `cpus` below)
    # one server process per CPU, each running its single-threaded encoder in its own event
    # loop thread (ENCODER_WORKERS 0): 1.39x / 1.41x the one-object requests of 1 encoder
    # thread per process, and 2 x 1 threads served 1.65x / 1.31x the requests of 1 process x
    # 2 (docs/benchmarks/service.md). Set explicitly: `cpus` is a quota, so the container
    # still sees every core of the host
    CADRET_PROCESSES: ${CADRET_PROCESSES:-2}
    CADRET_ENCODER_WORKERS: ${CADRET_ENCODER_WORKERS:-0}
    CADRET_TORCH_THREADS: ${CADRET_TORCH_THREADS:-1}
    CADRET_FAISS_THREADS: ${CADRET_FAISS_THREADS:-1}
    CADRET_INDEX_TYPE: ${CADRET_INDEX_TYPE:-auto}
    CADRET_DEVICE: ${CADRET_DEVICE:-cpu}
    CADRET_LOG_LEVEL: ${CADRET_LOG_LEVEL:-info}
    # passed through only when set in the shell or in .env (unset = the service default):
    #   CADRET_ADMIN_TOKEN   unset: admin endpoints disabled (or the secret below)
    #   CADRET_CAD_ROOT      unset: the embedded 3,049-model synthetic database
    #   CADRET_ALLOWED_ROOTS folders an admin rebuild may read (e.g. /data)
    CADRET_ADMIN_TOKEN:
    CADRET_CAD_ROOT:
    CADRET_ALLOWED_ROOTS:
    # the admin token as a compose secret instead (uncomment with `secrets:` below and at the
    # end; the file holds the token, one line):
    # CADRET_ADMIN_TOKEN_FILE: /run/secrets/cadret_admin_token
  # secrets: [cadret_admin_token]
  # hardening: nothing but the volume and /tmp is writable, no capability, no privilege gain
  read_only: true
  tmpfs:
    # the Prometheus multiprocess files of `cadret serve` and Python's temporary files
    - /tmp:size=256m,mode=1777
  cap_drop: [ALL]
  security_opt: [no-new-privileges:true]
  volumes:
    # generated default database, voxel and embedding caches, persisted index
    - cadret-data:/var/lib/cadret
    # a real CAD folder, read-only; then set CADRET_CAD_ROOT=/data/cads
    # - /srv/shapenet/ShapeNetCore.v2:/data/cads:ro
  healthcheck:
    # CMD-SHELL: the exec form is mangled by podman-compose 1.0
    test: ["CMD-SHELL", "python -c \"import urllib.request as u; u.urlopen('http://127.0.0.1:8000/health/ready', timeout=4)\""]
    interval: 30s
    timeout: 5s
    retries: 3
    # the first start generates the database and builds the index before it is ready
    start_period: 15m
  # longer than a server process's stop after SIGTERM (CADRET_DRAIN_S 1 + CADRET_SHUTDOWN_GRACE_S 15
  # + 6 s of app shutdown = 22 s; the supervisor kills at that + 2 s), so SIGKILL never cuts a
  # drain short; docs/RELIABILITY.md, tests/service/test_reliability.py compares them
  stop_grace_period: 45s
  cpus: ${CADRET_CPUS:-2}
  mem_limit: ${CADRET_MEMORY:-4g}

services:
  cadret:
    <<: *cadret
    ports:
      - "${CADRET_PUBLISH:-8000}:8000"

  # Replicas behind a reverse proxy (docs/DEPLOY.md, "Replicas"):
  #   docker compose --profile replicas up -d --scale cadret-replica=3   # then: curl localhost:8080/health/ready
  # Each replica is the service above without its published port; all mount one volume, name one
  # session and follow its index store's CURRENT, so a rebuild sent to any replica reaches all.
  cadret-replica:
    <<: *cadret
    profiles: ["replicas"]
    environment:
      <<: *cadret-env
      CADRET_PROCESSES: ${CADRET_REPLICA_PROCESSES:-1}
      CADRET_SERVE_SESSION: ${CADRET_SERVE_SESSION:-cadret-replicas}
  proxy:
    # HAProxy (deploy/haproxy/haproxy.cfg): re-resolves the replicas' DNS name as they scale,
    # sends requests only to replicas whose /health/ready answers 200 (least connections), and
    # sends a refused request again to another one. Where no registry serves images:
    # CADRET_PROXY_IMAGE=localhost/cadret-haproxy:bookworm, built from deploy/haproxy/Dockerfile
    image: ${CADRET_PROXY_IMAGE:-haproxy:2.8-alpine}
    profiles: ["replicas"]
    restart: unless-stopped
    ports:
      - "${CADRET_PROXY_PUBLISH:-8080}:8080"
    volumes:
      # a bind mount rather than `configs`, which podman-compose ignores
      - ./deploy/haproxy/haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    depends_on:
      cadret-replica:
        condition: service_healthy
    healthcheck:
      test: ["CMD-SHELL", "wget -qO- http://127.0.0.1:8080/proxy/health > /dev/null"]
      interval: 30s
      timeout: 5s
      retries: 3

volumes:
  cadret-data:

# secrets:
#   cadret_admin_token:
#     file: ./admin_token.txt
