#!/usr/bin/env bash
# Times tog-kernels against the Python references on the same data, pair by
# pair (A B A B after a warm-up; see kernels_vs_python.py).
#
#   tools/bench/kernels_vs_python.sh [PAIRS] [ROW...]   # from the repository root
#
# PAIRS default 7 (at least 5 for a result); ROW: only the table rows whose
# names start with it (iou, ssf_matmul, ssf_loop, encode, decode, rot;
# default all; the SSF rows at 1000 masks take minutes on the Python side).
# Python: $PYTHON, else .venv/bin/python, else python3 (needs numpy,
# pycocotools, shapely: tools/parity/requirements.txt). Ours: the release
# example kernels/examples/bench_kernels.rs, built into $CARGO_TARGET_DIR
# (default target/), or the binary in $KERNELS_BENCH_BIN as it is (to time
# another build of it). Both sides get the same thread budget (2):
# OMP/OpenBLAS/MKL threads for numpy, RAYON_NUM_THREADS for ours;
# pycocotools and shapely are single-threaded by design, so ours is also
# reported with 1 thread. Conversions (mask -> RLE, mask -> float32, rects ->
# shapely polygons, file -> BitMask) are excluded on both sides.
set -euo pipefail
PAIRS="${1:-7}"
shift || true
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
if [ "$PAIRS" -lt 5 ]; then echo "note: $PAIRS pairs; the issue's standard is at least 5" >&2; fi
export OMP_NUM_THREADS=2 OPENBLAS_NUM_THREADS=2 MKL_NUM_THREADS=2
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

if [ -n "${KERNELS_BENCH_BIN:-}" ]; then
  BIN="$KERNELS_BENCH_BIN"
else
  echo "== building ours (release)"
  cargo build --release -q -p tog-kernels --example bench_kernels
  BIN="$CARGO_TARGET_DIR/release/examples/bench_kernels"
fi
case "$BIN" in /*) ;; *) BIN="$ROOT/$BIN" ;; esac

echo "== generating data in $TMP"
"$PY" tools/bench/kernels_vs_python.py gen "$TMP"

echo "== timing, $PAIRS pairs per row after a warm-up (each pair: ours with 2 threads, python, ours with 1 thread)"
"$PY" tools/bench/kernels_vs_python.py run "$TMP" "$BIN" "$PAIRS" "$@"

echo "== OMP_NUM_THREADS=$OMP_NUM_THREADS OPENBLAS_NUM_THREADS=$OPENBLAS_NUM_THREADS MKL_NUM_THREADS=$MKL_NUM_THREADS for numpy; ours RAYON_NUM_THREADS=2 and 1; pycocotools and shapely run single-threaded"
"$PY" tools/bench/kernels_vs_python.py report "$TMP"
