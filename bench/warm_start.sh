#!/usr/bin/env bash
# Times `cadret serve` from process start to the first 200 of /health/ready, N times in a row
# on the existing cache (CADRET_CACHE_DIR, default ~/.cache/cadret): the first start after a
# checkpoint or database change re-embeds, the following ones are warm. Prints one line per start.
# Usage: bench/warm_start.sh [N=4] [PORT=8000]
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-4}"; port="${2:-8000}"
for i in $(seq 1 "$n"); do
  log="$(mktemp)"
  t0=$(date +%s.%N)
  CADRET_PORT="$port" .venv/bin/cadret serve > "$log" 2>&1 &
  pid=$!
  until curl -sf "localhost:$port/health/ready" > /dev/null 2>&1; do
    kill -0 "$pid" 2> /dev/null || { cat "$log"; exit 1; }
    sleep 0.05
  done
  t1=$(date +%s.%N)
  printf 'start %d: %.2f s to ready; service: %s\n' "$i" "$(echo "$t1 - $t0" | bc)" \
    "$(grep -o 'ready in [0-9.]* s: [^,]*, [0-9]* CADs, [a-z ]*' "$log" || true)"
  kill "$pid"; wait "$pid" 2> /dev/null || true
  rm -f "$log"
done
