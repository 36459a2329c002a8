#!/usr/bin/env bash
# The GPU path on a machine with an NVIDIA GPU: encoder throughput (float32 vs half precision),
# an index build of the 51,300-model database with CADRET_DEVICE=cuda, and /retrieve latency.
# Usage: bench/gpu_check.sh DB [WORK=/tmp/gpu-check]   (DB: `cadret synth cads --count 51300`)
# Prints one line per figure; needs torch with CUDA (a faiss with GPU support is used if present).
set -euo pipefail
cd "$(dirname "$0")/.."
db="${1:?usage: bench/gpu_check.sh DB [WORK]}"; work="${2:-/tmp/gpu-check}"
py="${PYTHON:-.venv/bin/python}"
mkdir -p "$work"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
"$py" - <<'PY'
import time, numpy as np, torch, faiss
from model.checkpoint import load_checkpoint
from model.encoder import FrozenEncoder, embed_numpy
from index.faiss_index import faiss_gpus
assert torch.cuda.is_available(), "torch sees no CUDA device"
print(f"torch {torch.__version__}, faiss {faiss.__version__}, faiss GPUs {faiss_gpus()}")
loaded = load_checkpoint("checkpoints/default"); enc = loaded.encoder.eval()
rng = np.random.default_rng(0)
occ = rng.random((4096, 32, 32, 32)) < 0.1; scale = rng.random((4096, 3)).astype(np.float32)
import copy
for name, model in (("fp32", FrozenEncoder(copy.deepcopy(enc).cuda().eval())),
                    ("fp16", FrozenEncoder(copy.deepcopy(enc).cuda().eval(), half=True))):
    for batch in (1, 64, 512):
        n = 64 if batch == 1 else 4096
        embed_numpy(model, occ[:batch], scale[:batch], batch_size=batch, device="cuda")
        torch.cuda.synchronize(); t = time.perf_counter()
        embed_numpy(model, occ[:n], scale[:n], batch_size=batch, device="cuda")
        torch.cuda.synchronize(); dt = time.perf_counter() - t
        print(f"encoder {name} batch {batch}: {n / dt:,.0f} objects/s")
cpu = embed_numpy(enc, occ[:256], scale[:256], batch_size=64, device="cpu")
half = embed_numpy(FrozenEncoder(copy.deepcopy(enc).cuda().eval(), half=True), occ[:256], scale[:256], device="cuda")
print(f"fp16 vs CPU fp32 embeddings: max |diff| {np.abs(cpu - half).max():.2e}, "
      f"min cosine {float((cpu * half).sum(1).min() / np.linalg.norm(half, axis=1).max()):.5f}")
PY
/usr/bin/time -v "$py" -m cadret index build --cads "$db" --checkpoint checkpoints/default \
  --out "$work/cache/index" --cache-dir "$work/cache" --device cuda 2> "$work/build.time" | tail -1
grep -E "Elapsed|Maximum resident" "$work/build.time"
CADRET_DEVICE=cuda "$py" bench/bench_pipeline.py --cads "$db" --cache "$work/cache" --requests 200
