#!/usr/bin/env bash
# Builds the cadret image with podman and checks it end to end:
#   1. the local base image (scripts/build_base_image.sh) when it is missing
#   2. the image, from the repository's Dockerfile
#   3. `cadret --help`, the numeric user 10001:10001 and the torch build inside the image
#   4. a cold start on a fresh volume (the default database is generated and the index
#      built), hardened as docker-compose.yml runs it (read-only root file system with a
#      tmpfs /tmp, every capability dropped, no-new-privileges, the admin token read from a
#      file, CADRET_ADMIN_TOKEN_FILE): waits for /health/ready, checks that the service runs
#      as uid 10001 and cannot write its root file system, runs the image's HEALTHCHECK
#      inside the container, sends one POST /retrieve and prints a summary of the answer,
#      lists the index versions with the admin token, and checks that the server processes
#      (one per core, at most 4) all answer
#   5. a warm start on the same volume: ready again, the same answer
#   6. cleanup (container and volume; the images stay as build cache)
# and prints the timings of every step.
#
# Made for hosts where Docker's engine does not run and no registry serves base images
# (podman with the runc runtime and cgroupfs); see docs/DEPLOY.md. Needs root.
#
# Environment (all optional):
#   IMAGE            image to build                         (localhost/cadret:latest)
#   BASE_IMAGE       base image                             (localhost/cadret-base:bookworm)
#   BUILD_BASE       1: build BASE_IMAGE when missing        (1; 0 to require it)
#   PORT             host port of the service               (18000)
#   NETWORK          publish: -p 127.0.0.1:PORT:8000, or host: the host network, CADRET_PORT=PORT   (publish)
#   READY_TIMEOUT    seconds to wait for /health/ready      (900)
#   STALL_TIMEOUT    fail when the startup stage/progress shown by /health/ready stays
#                    the same this long                     (300)
#   CA_BUNDLE        CA bundle given to pip in the build    (/etc/ssl/certs/ca-certificates.crt)
#   TORCH_WHEEL_DIR  folder with the torch CPU wheel        (/opt/wheels when it holds one)
#   PODMAN_RUNTIME   OCI runtime                            (/usr/bin/runc)
#   EXPECT_PROCESSES server processes that must answer /health/ready (min(2, nproc); the image
#                    runs one per core, at most 4)
#   KEEP             1: keep the container and the volume    (0)
#   SKIP_BUILD       1: use the existing IMAGE               (0)
#   SKIP_WARM        1: no warm restart                      (0)
#   SKIP_SERVICE     1: stop after the static checks (3.)    (0)
#   RUN_ARGS         extra `podman run` arguments for the service, e.g.
#                    "-e CADRET_TORCH_THREADS=2 -e CADRET_DEFAULT_DB_COUNT=200"   (none)
set -euo pipefail

repo="$(cd "$(dirname "$0")/.." && pwd)"
IMAGE="${IMAGE:-localhost/cadret:latest}"
BASE_IMAGE="${BASE_IMAGE:-localhost/cadret-base:bookworm}"
SERVICE_UID=10001  # the Dockerfile's USER
BUILD_BASE="${BUILD_BASE:-1}"
PORT="${PORT:-18000}"
NETWORK="${NETWORK:-publish}"
READY_TIMEOUT="${READY_TIMEOUT:-900}"
STALL_TIMEOUT="${STALL_TIMEOUT:-300}"
CA_BUNDLE="${CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}"
PODMAN_RUNTIME="${PODMAN_RUNTIME:-/usr/bin/runc}"
KEEP="${KEEP:-0}"
EXPECT_PROCESSES="${EXPECT_PROCESSES:-$(( $(nproc) < 2 ? $(nproc) : 2 ))}"
SKIP_BUILD="${SKIP_BUILD:-0}"
SKIP_WARM="${SKIP_WARM:-0}"
SKIP_SERVICE="${SKIP_SERVICE:-0}"
read -r -a run_args <<< "${RUN_ARGS:-}"
if [[ -z "${TORCH_WHEEL_DIR+set}" ]]; then
    TORCH_WHEEL_DIR=""
    if compgen -G "/opt/wheels/torch-2.13.0+cpu-*.whl" >/dev/null; then TORCH_WHEEL_DIR=/opt/wheels; fi
fi

name="cadret-check-$$"
volume="cadret-check-$$"
work="$(mktemp -d /tmp/cadret-check.XXXXXX)"
CHECK_NAME=container_check
# shellcheck source=scripts/check_lib.sh
source "$repo/scripts/check_lib.sh"


# runc + cgroupfs + no default ulimits: what works on these machines (no systemd, and the
# container may not raise limits above the host's)
cat > "$work/containers.conf" <<'EOF'
[containers]
default_ulimits = []
EOF
export CONTAINERS_CONF="$work/containers.conf"
PODMAN=(podman --runtime "$PODMAN_RUNTIME" --cgroup-manager=cgroupfs)
command -v podman >/dev/null || fail "podman not found (apt-get install podman runc)"
command -v python3 >/dev/null || fail "python3 not found on the host (the probe uses it)"

service_log() {  # the service's log without the probes' access lines
    "${PODMAN[@]}" logs "$name" 2>&1 | grep -v '"GET /health/' | tail -n "${1:-40}" | sed 's/^/    | /' || true
}

cleanup() {
    local rc=$?
    if [[ $KEEP == 1 ]]; then
        log "KEEP=1: container $name and volume $volume left in place"
    else
        "${PODMAN[@]}" rm -f -t 5 "$name" >/dev/null 2>&1 || true
        "${PODMAN[@]}" volume rm -f "$volume" >/dev/null 2>&1 || true
    fi
    rm -rf "$work"
    if ((${#timings[@]})); then
        log "timings:"
        printf '    %s\n' "${timings[@]}"
    fi
    if [[ $rc == 0 ]]; then log "OK"; else log "exit status $rc"; fi
}
trap cleanup EXIT

# ------------------------------------------------------------------ 1. base image
if ! "${PODMAN[@]}" image exists "$BASE_IMAGE"; then
    [[ $BUILD_BASE == 1 ]] || fail "base image $BASE_IMAGE missing and BUILD_BASE=0"
    log "building base image $BASE_IMAGE (debootstrap)"
    t0=$(now)
    BASE_IMAGE="$BASE_IMAGE" PODMAN="${PODMAN[*]}" "$repo/scripts/build_base_image.sh"
    record "base image (debootstrap+import)" "$(since "$t0")"
else
    log "base image $BASE_IMAGE present"
fi

# ------------------------------------------------------------------ 2. image
[[ -f "$repo/checkpoints/default/config.json" ]] \
    || fail "checkpoints/default/config.json missing: the image ships the checkpoint"
if [[ $SKIP_BUILD != 1 ]]; then
    build=("${PODMAN[@]}" build --format docker --network host
           --build-arg "BASE_IMAGE=$BASE_IMAGE" -t "$IMAGE" -f "$repo/Dockerfile")
    if [[ -s "$CA_BUNDLE" ]]; then build+=(--secret "id=cacert,src=$CA_BUNDLE"); fi
    if [[ -n "$TORCH_WHEEL_DIR" ]]; then
        build+=(-v "$TORCH_WHEEL_DIR:$TORCH_WHEEL_DIR:ro" --build-arg "TORCH_WHEEL_DIR=$TORCH_WHEEL_DIR")
    fi
    log "building $IMAGE: ${build[*]} $repo"
    t0=$(now)
    "${build[@]}" "$repo"
    record "image build" "$(since "$t0")"
fi
"${PODMAN[@]}" image inspect --format 'image {{.Id}}: {{.Size}} bytes' "$IMAGE"

# ------------------------------------------------------------------ 3. static checks
run_once=("${PODMAN[@]}" run --rm --ulimit host --network none "$IMAGE")
"${run_once[@]}" cadret --help > "$work/help.txt" || fail "cadret --help failed in the image"
grep -q "serve" "$work/help.txt" || fail "cadret --help lists no 'serve'"
log "cadret --help inside the image: OK ($(grep -c . "$work/help.txt") lines)"
image_user="$("${PODMAN[@]}" image inspect --format '{{.Config.User}}' "$IMAGE")"
[[ "$image_user" == "$SERVICE_UID:$SERVICE_UID" ]] \
    || fail "the image's USER is '$image_user', not the numeric $SERVICE_UID:$SERVICE_UID"
user="$("${run_once[@]}" id -u):$("${run_once[@]}" id -g)"
[[ "$user" == "$SERVICE_UID:$SERVICE_UID" ]] || fail "the image runs as $user, not $SERVICE_UID:$SERVICE_UID"
log "image USER $image_user; runs as uid:gid $user"
t0=$(now)
"${run_once[@]}" python -c "import torch, faiss, fastapi; assert not torch.version.cuda; print('torch', torch.__version__, '(CPU), faiss', faiss.__version__)"
record "container run: import torch+faiss" "$(since "$t0")"
health="$("${PODMAN[@]}" image inspect --format '{{json .Config.Healthcheck}}' "$IMAGE")"
[[ "$health" == *health/ready* ]] || fail "the image has no HEALTHCHECK on /health/ready: $health"

if [[ $SKIP_SERVICE == 1 ]]; then log "SKIP_SERVICE=1: no service start"; exit 0; fi

# ------------------------------------------------------------------ 4./5. cold and warm start
net=(--network host -e "CADRET_PORT=$PORT")
case $NETWORK in
    publish) net=(-p "127.0.0.1:$PORT:8000") ;;
    host) ;;
    *) fail "NETWORK must be publish or host, not $NETWORK" ;;
esac
"${PODMAN[@]}" volume create "$volume" >/dev/null
# the admin token as a secret file, readable by the service user only through the bind mount
token="check-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
printf '%s\n' "$token" > "$work/admin_token"
chmod 0644 "$work/admin_token"
# what docker-compose.yml sets: read-only root, tmpfs /tmp, no capabilities, no privilege gain
harden=(--read-only --read-only-tmpfs=false --tmpfs /tmp:rw,size=256m,mode=1777
        --cap-drop ALL --security-opt no-new-privileges
        -v "$work/admin_token:/run/secrets/cadret_admin_token:ro"
        -e CADRET_ADMIN_TOKEN_FILE=/run/secrets/cadret_admin_token)

start_service() {  # $1: label
    log "$1 start: container $name, volume $volume -> /var/lib/cadret"
    "${PODMAN[@]}" rm -f -t 5 "$name" >/dev/null 2>&1 || true
    t0=$(now)
    # podman schedules the HEALTHCHECK with systemd timers; without systemd it logs an error
    # and schedules nothing, so the check is run by hand below (`podman healthcheck run`)
    "${PODMAN[@]}" run -d --name "$name" --ulimit host "${net[@]}" "${harden[@]}" \
        -v "$volume:/var/lib/cadret" "${run_args[@]}" "$IMAGE" >/dev/null
    python3 "$repo/scripts/container_probe.py" wait --port "$PORT" --timeout "$READY_TIMEOUT" --stall "$STALL_TIMEOUT" \
        --alive-cmd "${PODMAN[*]} container inspect --format {{.State.Running}} $name" \
        || { service_log; fail "$1 start: not ready"; }
    record "$1 start to /health/ready" "$(since "$t0")"
    local uid
    uid="$("${PODMAN[@]}" exec "$name" id -u)"
    [[ "$uid" == "$SERVICE_UID" ]] || fail "$1 start: the service runs as uid $uid"
    if "${PODMAN[@]}" exec "$name" sh -c 'touch /opt/venv/.w || touch /.w' 2>/dev/null; then
        fail "$1 start: the root file system is writable"
    fi
    log "$1 start: the service runs as uid $uid on a read-only root file system"
    # the image's own HEALTHCHECK command, executed by podman inside the container
    "${PODMAN[@]}" healthcheck run "$name" \
        || fail "$1 start: the image's HEALTHCHECK failed inside the container"
    log "$1 start: podman healthcheck run (inside the container): healthy"
    t0=$(now)
    python3 "$repo/scripts/container_probe.py" retrieve --port "$PORT" --out "$work/$1.json" \
        || { service_log; fail "$1 start: POST /retrieve failed"; }
    record "$1 first POST /retrieve" "$(since "$t0")"
    python3 "$repo/scripts/container_probe.py" versions --port "$PORT" --token-file "$work/admin_token" \
        || { service_log; fail "$1 start: GET /index/versions with the token file's token failed"; }
    python3 "$repo/scripts/container_probe.py" processes --port "$PORT" --expect "$EXPECT_PROCESSES" \
        || { service_log; fail "$1 start: fewer than $EXPECT_PROCESSES server processes answered"; }
    log "$1 start: service log (health probes left out):"
    service_log 12
}

start_service cold
if [[ $SKIP_WARM != 1 ]]; then
    # the compose stop_grace_period: more than a server process's 22 s stop bound (+ 2 s, the supervisor's kill)
    "${PODMAN[@]}" stop -t 45 "$name" >/dev/null
    start_service warm
    python3 "$repo/scripts/container_probe.py" same "$work/cold.json" "$work/warm.json" \
        || fail "the warm start answers differently from the cold one"
fi
"${PODMAN[@]}" volume inspect --format '{{.Mountpoint}}' "$volume" | xargs du -sh \
    | sed 's/^/volume size: /' || true
