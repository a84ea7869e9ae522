#!/usr/bin/env bash
# Full-size parity check of the mask decoder (not a test: needs torch and the
# random ViT-L weights of sam_vs_torch.sh): 64 point prompts decoded by ours
# and by segment-anything on the same saved embedding; prints the largest
# differences of the low-res logits and the IoU predictions.
# Usage (repo root): tools/bench/sam_decoder_parity.sh
set -euo pipefail
PY=${PY:-.venv/bin/python}
W=${SAM_BENCH_WEIGHTS:-/var/tmp/sam_vit_l_random.safetensors}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/var/tmp/tog-target}
[ -f "$W" ] || "$PY" tools/bench/sam_vs_torch.py "$W" make-weights
EMB=${W%.safetensors}_emb.safetensors
[ -f "$EMB" ] || "$PY" tools/bench/sam_vs_torch.py "$W" embed "$EMB" >/dev/null
cargo build --release -p tog-sam --example bench
OUT=$(mktemp -d)
"$PY" tools/bench/sam_vs_torch.py "$W" decparity "$EMB" "$OUT/ref.safetensors" >/dev/null
"$CARGO_TARGET_DIR/release/examples/bench" "$W" decparity "$EMB" "$OUT/ours.safetensors" >/dev/null
"$PY" - "$OUT" <<'PYEOF'
import sys
from safetensors.numpy import load_file
r, o = load_file(sys.argv[1] + "/ref.safetensors"), load_file(sys.argv[1] + "/ours.safetensors")
for k in ("low", "iou"):
    d = abs(r[k].astype("float64") - o[k].astype("float64"))
    print(f"{k}: shape {r[k].shape}, max |ref| {abs(r[k]).max():.3g}, max |diff| {d.max():.3g}, mean |diff| {d.mean():.3g}, "
          f"sign flips {int(((r[k] > 0) != (o[k] > 0)).sum())}")
PYEOF
rm -rf "$OUT"
