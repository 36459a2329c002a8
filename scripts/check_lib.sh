# Logging and step timings shared by scripts/container_check.sh and scripts/replicas_check.sh
# (sourced, not run). Set CHECK_NAME (the log prefix) first; define on_fail to print what helps
# before a failure exits.
declare -a timings=()

log() { printf '[%s %s] %s\n' "$CHECK_NAME" "$(date +%H:%M:%S)" "$*"; }
fail() {
    log "FAILED: $*"
    if declare -F on_fail >/dev/null; then on_fail; fi
    exit 1
}
now() { date +%s.%N; }
since() { python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$1" "$(now)"; }
record() { timings+=("$(printf '%-44s %8s s' "$1" "$2")"); log "$1: $2 s"; }
