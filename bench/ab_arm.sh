#!/usr/bin/env bash
# One arm of an issue-#19 A/B (docs/EXPERIMENTS.md): trains the shipped recipe (GEO50: listwise,
# 4 proxy neighbours, proxy 0.5 / 0.5, seed 0, one thread) with the extra `cadret train` options
# given, then the four validations every arm of that page reports: the 194 validation objects,
# the 880 held-out seed-9 objects in true, fitted (to the points; to the floor, `_fitf`) and detector
# boxes, the real ShapeNet models scanned (when bench/realcad_set.sh has made them) and the real scene.
#
#   bench/ab_arm.sh NAME STEPS [cadret train options...]      e.g. bench/ab_arm.sh REFIT 450 --refit 0.5 --refit-scans DIR
#
# env: DATA (default /work/data) holds scans_seen, proxy, scans_seen_v9{,_fitc,_fitf,_pred} (made by the
# commands at the top of docs/RESULTS.md and docs/EXPERIMENTS.md); SCANS / PROXY override the
# training set; OUT (default $DATA/ab) gets NAME.ckpt and one text or JSON file per validation;
# FLOOR sets the re-rank overlap's floor layers of every validation (default: the service's).
# An arm whose checkpoint is complete is not trained again; options after STEPS may repeat
# earlier ones (`--seed 1`): the last wins.
set -euo pipefail
cd "$(dirname "$0")/.."
NAME=$1; STEPS=$2; shift 2
DATA=${DATA:-/work/data}
DB=${DB:-$HOME/.cache/cadret/default-db-3049-seed0}; VOX=${VOX:-$HOME/.cache/cadret/voxels}
SCANS=${SCANS:-$DATA/scans_seen}; PROXY=${PROXY:-$DATA/proxy}; OUT=${OUT:-$DATA/ab}
BIN=${BIN:-.venv/bin}
FL=(${FLOOR:+--floor-layers "$FLOOR"})
mkdir -p "$OUT"
# 15 steps an epoch on 1,703 scans of 64 (more on larger sets): epochs only bound the run
if [ "$STEPS" -le 150 ]; then EP=(--epochs 10 --val-every 100); else EP=(--epochs $((STEPS / 15)) --val-every 150); fi
CK=$OUT/$NAME.ckpt
if [ ! -f "$CK/record.json" ] || grep -q '"partial": true' "$CK/record.json"; then
  "$BIN/cadret" train --cads "$DB" --voxel-cache "$VOX" --scans "$SCANS" --proxy-cache "$PROXY" --out "$CK" \
    "${EP[@]}" --max-steps "$STEPS" --seed 0 --threads 1 --batch-size 64 --objective listwise --neighbours 4 \
    --proxy-weights 0.5 0.5 "$@" > "$OUT/$NAME.train.log" 2>&1
fi
export OMP_NUM_THREADS=1 PYTHONPATH=.
"$BIN/python" bench/rerank_select.py --checkpoint "$CK" --cads "$DB" --scans "$DATA/scans_seen" --voxel-cache "$VOX" \
  --threads 1 --variants checkpoint "${FL[@]}" > "$OUT/$NAME.val.txt" 2>&1
for set in "" _fitc _fitf _pred; do
  "$BIN/python" bench/rerank_select.py --checkpoint "$CK" --cads "$DB" --scans "$DATA/scans_seen_v9$set" --split train \
    --voxel-cache "$VOX" --threads 1 --variants checkpoint "${FL[@]}" > "$OUT/$NAME.v9$set.txt" 2>&1
done
if [ -f "$DATA/scans_realcad/manifest.json" ]; then  # the real ShapeNet models scanned (bench/realcad_set.sh)
  "$BIN/python" bench/rerank_select.py --checkpoint "$CK" --cads "$DATA/realcad_db" --scans "$DATA/scans_realcad" --split train \
    --voxel-cache "$VOX" --threads 1 --variants checkpoint "${FL[@]}" > "$OUT/$NAME.realcad.txt" 2>&1
fi
"$BIN/cadret" evaluate-real --checkpoint "$CK" --cads "$DB" --voxel-cache "$VOX" "${FL[@]}" --json "$OUT/$NAME.real.json" > "$OUT/$NAME.real.log" 2>&1
echo "$NAME: $(tail -n 1 "$OUT/$NAME.v9.txt")"
