#!/usr/bin/env bash
# Benchmark (not a test): DINO ViT-S/8 (tog-affcorrs) vs timm, full-size,
# timm's random weights loaded by both, same thread count, runs alternating
# pair by pair (see dino_vs_timm.py).
# Usage: tools/bench/dino_vs_timm.sh [threads] [pairs] [cases]
#   threads default 2, pairs default 7, cases comma-separated
#   (s8_224,s4_256x344; default both)
# Needs the parity venv (PYTHON, default .venv/bin/python) with
# tools/parity/requirements.txt installed; builds into $CARGO_TARGET_DIR
# (default target/).
set -euo pipefail
cd "$(dirname "$0")/../.."
THREADS="${1:-2}"
PAIRS="${2:-7}"
CASES="${3:-s8_224,s4_256x344}"
PYTHON="${PYTHON:-.venv/bin/python}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
cargo build --release -q -p tog-affcorrs --example dino_bench
OMP_NUM_THREADS="$THREADS" "$PYTHON" tools/bench/dino_vs_timm.py \
    "$CARGO_TARGET_DIR/release/examples/dino_bench" --threads "$THREADS" --pairs "$PAIRS" --cases "$CASES"
