#!/usr/bin/env bash
# The real-CAD scan set (docs/EXPERIMENTS.md, "Scans of the real ShapeNet models"): the 28 real
# ShapeNet models of ../shared/realdata (v2, v2-more, v1) scanned by the simulator, retrieved from
# the default synthetic database plus those 28. Links only: nothing of realdata enters the repo.
#
#   bench/realcad_set.sh [DATA]      -> DATA/realcads (the 28), DATA/realcad_db (3,049 + 28),
#                                       DATA/scans_realcad (80 scenes, seed 21)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-/work/data}
REAL=${REAL:-../shared/realdata}
DB=${DB:-$HOME/.cache/cadret/default-db-3049-seed0}
BIN=${BIN:-.venv/bin}
REAL=$(realpath "$REAL")
[ -d "$REAL/shapenet-v2" ] || { echo "no real ShapeNet models under $REAL" >&2; exit 1; }
link_models() {  # link_models SRC_ROOT DEST_ROOT: every <synset>/<model> folder of SRC linked into DEST
  for syn in "$1"/[0-9]*/; do
    s=$(basename "$syn"); mkdir -p "$2/$s"
    for m in "$syn"*/; do ln -sfn "$(realpath "$m")" "$2/$s/$(basename "$m")"; done
  done
}
for d in shapenet-v2 shapenet-v2-more shapenet-v1; do
  link_models "$REAL/$d" "$DATA/realcads"
  link_models "$REAL/$d" "$DATA/realcad_db"
done
link_models "$DB" "$DATA/realcad_db"
cp "$DB/taxonomy.json" "$DATA/realcad_db/"
[ -f "$DATA/scans_realcad/manifest.json" ] || "$BIN/cadret" synth scans --cads "$DATA/realcad_db" \
  --sources "$DATA/realcads" --out "$DATA/scans_realcad" --scenes 80 --seed 21 --workers 2
