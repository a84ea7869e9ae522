#!/usr/bin/env bash
# Benchmark (not a test): tog-sam vs segment-anything (PyTorch CPU), the same
# random weights, same thread count, runs alternating pair by pair after a
# warm-up (see sam_vs_torch.py).
# Usage: tools/bench/sam_vs_torch.sh [threads] [pairs] [modes]
#   threads default 2, pairs default 5, modes comma-separated (encoder,
#   decoder, amgN, amgallN, decN, decallN; default encoder,decoder,amg16,amg32)
# REF_TUNED=1 adds a reference server with our malloc settings (GLIBC_TUNABLES),
# the like-for-like row. SAM_MODEL: vit_b, vit_l (default) or vit_h.
# The random weights (made by segment-anything, seeded) and the test image's
# embedding (for decN) are written once to SAM_BENCH_WEIGHTS (default
# $CARGO_TARGET_DIR/bench/sam_<model>_random.safetensors) and its _emb twin.
# Needs the parity venv (PYTHON, default .venv/bin/python) with
# tools/parity/requirements.txt installed; builds into $CARGO_TARGET_DIR
# (default target/). ViT-L's encoder takes ~35 s a run per side: for a quick
# check of the script use SAM_MODEL=vit_b with 1 pair and small modes.
set -euo pipefail
cd "$(dirname "$0")/../.."
THREADS="${1:-2}"
PAIRS="${2:-5}"
MODES="${3:-encoder,decoder,amg16,amg32}"
PYTHON="${PYTHON:-.venv/bin/python}"
MODEL="${SAM_MODEL:-vit_l}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
W="${SAM_BENCH_WEIGHTS:-$CARGO_TARGET_DIR/bench/sam_${MODEL}_random.safetensors}"
EMB="${W%.safetensors}_emb.safetensors"
[ -f "$W" ] || "$PYTHON" tools/bench/sam_vs_torch.py make-weights "$MODEL" "$W"
[ -f "$EMB" ] || OMP_NUM_THREADS="$THREADS" "$PYTHON" tools/bench/sam_vs_torch.py embed "$MODEL" "$W" "$EMB"
cargo build --release -q -p tog-sam --example sam_bench
TUNED=()
[ "${REF_TUNED:-0}" = 1 ] && TUNED=(--ref-tuned)
OMP_NUM_THREADS="$THREADS" "$PYTHON" tools/bench/sam_vs_torch.py bench \
    "$CARGO_TARGET_DIR/release/examples/sam_bench" "$MODEL" "$W" "$EMB" \
    --threads "$THREADS" --pairs "$PAIRS" --modes "$MODES" ${TUNED[@]+"${TUNED[@]}"}
