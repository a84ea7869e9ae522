#!/usr/bin/env bash
# SAM ViT-L, ours (tog-sam, release) vs segment-anything (PyTorch CPU, 2 threads),
# same random weights, same machine, one run. Peak RSS from /usr/bin/time -v.
# Usage (repo root): tools/bench/sam_vs_torch.sh [MODES...]   (default: encoder decoder amg16 amg32)
# decN / decallN time the generator on a saved embedding of the test image (decoding only).
# Ours runs as the `tog` binary does, with tog_nn::alloc::reuse_freed_memory(); REF_TUNED=1 adds
# a reference row with the same malloc settings (GLIBC_TUNABLES), for a like-for-like ratio.
set -euo pipefail
PY=${PY:-.venv/bin/python}
W=${SAM_BENCH_WEIGHTS:-/var/tmp/sam_vit_l_random.safetensors}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/var/tmp/tog-target}
MODES=${*:-encoder decoder amg16 amg32}
[ -f "$W" ] || "$PY" tools/bench/sam_vs_torch.py "$W" make-weights
EMB=${W%.safetensors}_emb.safetensors
case "$MODES" in *dec*) [ -f "$EMB" ] || "$PY" tools/bench/sam_vs_torch.py "$W" embed "$EMB" >/dev/null ;; esac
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
  run "torch" "$PY" tools/bench/sam_vs_torch.py "$W" "$m" "$EMB"
  if [ "${REF_TUNED:-0}" = 1 ]; then
    run "torch-tm" env GLIBC_TUNABLES=glibc.malloc.mmap_threshold=1073741824:glibc.malloc.trim_threshold=1073741824 \
      "$PY" tools/bench/sam_vs_torch.py "$W" "$m" "$EMB"
  fi
  run "tog-sam" "$BIN" "$W" "$m" "$EMB"
done
