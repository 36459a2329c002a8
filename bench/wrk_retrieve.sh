#!/usr/bin/env bash
# Load test of a running service with wrk (a C load generator, so the client costs little CPU):
# POST /retrieve with N bit-packed 32^3 voxel objects per request, C connections, D seconds.
# Usage: bench/wrk_retrieve.sh [URL=http://127.0.0.1:8000] [C=16] [D=15] [N=1]   (needs `wrk`)
set -euo pipefail
cd "$(dirname "$0")/.."
url="${1:-http://127.0.0.1:8000}"; conns="${2:-16}"; secs="${3:-15}"; per="${4:-1}"
lua="$(mktemp --suffix .lua)"
.venv/bin/python - "$lua" "$per" <<'PY'
import base64, json, sys
import numpy as np
g = np.zeros((32, 32, 32), bool)
g[4:28, 2:20, 6:26] = True  # seat block
g[4:8, 2:30, 6:10] = True  # a back post
obj = {"voxels": {"packed": base64.b64encode(np.packbits(g.reshape(-1))).decode()},
       "resolution": 32, "scale": [0.5, 0.7, 0.5]}
body = json.dumps({"objects": [obj] * int(sys.argv[2]), "top_k": 5})
with open(sys.argv[1], "w") as f:
    f.write('wrk.method = "POST"\nwrk.headers["Content-Type"] = "application/json"\n')
    f.write("wrk.body = " + json.dumps(body) + "\n")
PY
wrk -t1 -c"$conns" -d"${secs}s" -s "$lua" "$url/retrieve"
rm -f "$lua"
