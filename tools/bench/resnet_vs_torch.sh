#!/usr/bin/env bash
# Benchmark (not a test): tog-resnet vs torchvision ResNet-50 (random weights),
# same thread count, runs alternating pair by pair (see resnet_vs_torch.py).
# Usage: tools/bench/resnet_vs_torch.sh [threads] [pairs] [cases]
#   threads default 2, pairs default 9, cases comma-separated
#   (b1_224,b1_256,b16_256,pyramid_800x1088; default all)
# Needs the parity venv (PYTHON, default .venv/bin/python) with
# tools/parity/requirements.txt installed.
set -euo pipefail
cd "$(dirname "$0")/../.."
THREADS="${1:-2}"
PAIRS="${2:-9}"
CASES="${3:-b1_224,b1_256,b16_256,pyramid_800x1088}"
PYTHON="${PYTHON:-.venv/bin/python}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
cargo build --release -q -p tog-resnet --example resnet_bench
OMP_NUM_THREADS="$THREADS" "$PYTHON" tools/bench/resnet_vs_torch.py \
    "$CARGO_TARGET_DIR/release/examples/resnet_bench" --threads "$THREADS" --pairs "$PAIRS" --cases "$CASES"
