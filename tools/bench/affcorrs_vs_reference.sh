#!/usr/bin/env bash
# Benchmark (not a test): tog-affcorrs vs UCL-AffCorrs, same random ViT-S/8 and
# images, alternating pairs (see affcorrs_vs_reference.py).
# Usage: tools/bench/affcorrs_vs_reference.sh AFFCORRS_SRC DINO_SRC [threads] [pairs] [whole pairs]
#   AFFCORRS_SRC, DINO_SRC: checkouts of RPL-CS-UCL/UCL-AffCorrs and facebookresearch/dino.
# Needs the parity venv (PYTHON, default .venv/bin/python) with tools/parity/requirements.txt
# and pydensecrf2 installed.
set -euo pipefail
cd "$(dirname "$0")/../.."
[ $# -ge 2 ] || { echo "usage: $0 AFFCORRS_SRC DINO_SRC [threads] [pairs] [whole pairs]" >&2; exit 2; }
PYTHON="${PYTHON:-.venv/bin/python}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
cargo build --release -q -p tog-affcorrs --example affcorrs_server
OMP_NUM_THREADS="${3:-2}" "$PYTHON" tools/bench/affcorrs_vs_reference.py "$CARGO_TARGET_DIR/release/examples/affcorrs_server" \
    --affcorrs-src "$1" --dino-src "$2" --threads "${3:-2}" --pairs "${4:-5}" --whole-pairs "${5:-5}"
