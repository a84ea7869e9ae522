#!/usr/bin/env bash
# Times tog-kernels against the Python references on the same data, in one run.
#
#   tools/bench/kernels_vs_python.sh [ROUNDS]    # from the repository root
#
# Python: $PYTHON, else .venv/bin/python, else python3 (needs numpy,
# pycocotools, shapely: tools/parity/requirements.txt). Ours: the release
# example kernels/examples/bench_kernels.rs. Both sides get the same thread
# budget (2): OMP/OpenBLAS/MKL threads for numpy, RAYON_NUM_THREADS for ours;
# pycocotools and shapely are single-threaded by design, so ours is also
# reported with 1 thread. Conversions (mask -> RLE, mask -> float32, rects ->
# shapely polygons, file -> BitMask) are excluded on both sides.
set -euo pipefail
ROUNDS="${1:-3}"
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
export OMP_NUM_THREADS=2 OPENBLAS_NUM_THREADS=2 MKL_NUM_THREADS=2
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

echo "== building ours (release)"
cargo build --release -q -p tog-kernels --example bench_kernels
BIN="${CARGO_TARGET_DIR:-$ROOT/target}/release/examples/bench_kernels"

echo "== generating data in $TMP"
"$PY" tools/bench/kernels_vs_python.py gen "$TMP"

echo "== timing, $ROUNDS rounds (each: ours with 2 and 1 threads, then python, per operation)"
"$PY" tools/bench/kernels_vs_python.py run "$TMP" "$BIN" "$ROUNDS"

echo "== $(nproc) cores, load average now: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "== OMP_NUM_THREADS=$OMP_NUM_THREADS OPENBLAS_NUM_THREADS=$OPENBLAS_NUM_THREADS MKL_NUM_THREADS=$MKL_NUM_THREADS for numpy; ours RAYON_NUM_THREADS=2 (ratio column) and 1; pycocotools and shapely run single-threaded"
"$PY" tools/bench/kernels_vs_python.py report "$TMP"
