#!/usr/bin/env bash
# Full-size parity check of the mask decoder (not a test: needs torch and the
# random weights of sam_vs_torch.sh): 64 point prompts decoded by ours and by
# segment-anything on the same saved embedding; prints the largest
# differences of the low-res logits and the IoU predictions.
# Usage (repo root): tools/bench/sam_decoder_parity.sh
# SAM_MODEL (default vit_l), SAM_BENCH_WEIGHTS, PYTHON and CARGO_TARGET_DIR
# as in sam_vs_torch.sh (defaults inside the clone).
set -euo pipefail
cd "$(dirname "$0")/../.."
PYTHON="${PYTHON:-.venv/bin/python}"
MODEL="${SAM_MODEL:-vit_l}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
W="${SAM_BENCH_WEIGHTS:-$CARGO_TARGET_DIR/bench/sam_${MODEL}_random.safetensors}"
EMB="${W%.safetensors}_emb.safetensors"
[ -f "$W" ] || "$PYTHON" tools/bench/sam_vs_torch.py make-weights "$MODEL" "$W"
[ -f "$EMB" ] || "$PYTHON" tools/bench/sam_vs_torch.py embed "$MODEL" "$W" "$EMB"
cargo build --release -q -p tog-sam --example sam_bench
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
"$PYTHON" tools/bench/sam_vs_torch.py decparity "$MODEL" "$W" "$EMB" "$OUT/ref.safetensors"
printf 'decparity %s\nquit\n' "$OUT/ours.safetensors" |
    "$CARGO_TARGET_DIR/release/examples/sam_bench" "$MODEL" "$W" "$EMB" >/dev/null
"$PYTHON" - "$OUT" <<'PYEOF'
import sys
from safetensors.numpy import load_file
r, o = load_file(sys.argv[1] + "/ref.safetensors"), load_file(sys.argv[1] + "/ours.safetensors")
for k in ("low", "iou"):
    d = abs(r[k].astype("float64") - o[k].astype("float64"))
    print(f"{k}: shape {r[k].shape}, max |ref| {abs(r[k]).max():.3g}, max |diff| {d.max():.3g}, mean |diff| {d.mean():.3g}, "
          f"sign flips {int(((r[k] > 0) != (o[k] > 0)).sum())}")
PYEOF
