#!/usr/bin/env bash
# Benchmark (not a test): tog-clip vs PyTorch transformers on full-size CLIP
# ViT-B/32 with random weights, same thread count, one run on this machine.
# Usage: tools/bench/clip_vs_torch.sh [threads]   (default 2)
# Needs the parity venv (PYTHON, default .venv/bin/python) with
# tools/parity/requirements.txt installed.
set -euo pipefail
cd "$(dirname "$0")/../.."
THREADS="${1:-2}"
PYTHON="${PYTHON:-.venv/bin/python}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/tog-target}"
cargo build --release -q -p tog-clip --example clip_bench
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
RAYON_NUM_THREADS="$THREADS" "$CARGO_TARGET_DIR/release/examples/clip_bench" | tee "$TMP/ours.jsonl"
BENCH_THREADS="$THREADS" OMP_NUM_THREADS="$THREADS" "$PYTHON" tools/bench/clip_torch.py | tee "$TMP/torch.jsonl"
"$PYTHON" tools/bench/clip_torch.py --table "$TMP/ours.jsonl" "$TMP/torch.jsonl"
