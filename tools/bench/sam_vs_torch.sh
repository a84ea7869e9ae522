#!/usr/bin/env bash
# SAM ViT-L, ours (tog-sam, release) vs segment-anything (PyTorch CPU, 2 threads),
# same random weights, same machine, one run. Peak RSS from /usr/bin/time -v.
# Usage (repo root): tools/bench/sam_vs_torch.sh [MODES...]   (default: encoder decoder amg16 amg32)
set -euo pipefail
PY=${PY:-/work/venv/bin/python}
W=${SAM_BENCH_WEIGHTS:-/var/tmp/sam_vit_l_random.safetensors}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/var/tmp/tog-target}
MODES=${*:-encoder decoder amg16 amg32}
[ -f "$W" ] || "$PY" tools/bench/sam_vs_torch.py "$W" make-weights
cargo build --release -p tog-sam --example bench
BIN="$CARGO_TARGET_DIR/release/examples/bench"
run() { # label cmd...
  local log; log=$(mktemp)
  local out; out=$(/usr/bin/time -v "${@:2}" 2>"$log" | tail -1)
  local rss; rss=$(grep "Maximum resident" "$log" | awk '{print $6}')
  printf '%-10s %s peak_rss_gib=%.2f\n' "$1" "$out" "$(echo "$rss / 1048576" | bc -l)"
  rm -f "$log"
}
for m in $MODES; do
  run "torch" "$PY" tools/bench/sam_vs_torch.py "$W" "$m"
  run "tog-sam" "$BIN" "$W" "$m"
done
