#!/usr/bin/env bash
# Rebuilds examples/demo/kb from the reference images with `tog kb add`.
# Usage (repo root): bash examples/demo/make_kb.sh [path/to/tog]
set -euo pipefail
TOG="${1:-cargo run -q --release --}"
D=examples/demo
rm -rf "$D/kb"
$TOG kb add "$D/kb" --key hammer_01 --image "$D/reference/hammer_01.png" \
  --mask "$D/reference/hammer_01_object.png" --affordance grasp="$D/reference/hammer_01_grasp.png" \
  --description "a hammer with a brown wooden handle and a grey head"
$TOG kb add "$D/kb" --key mug_01 --image "$D/reference/mug_01.png" \
  --mask "$D/reference/mug_01_object.png" --affordance grasp="$D/reference/mug_01_grasp.png" \
  --affordance contain="$D/reference/mug_01_contain.png" --description "a blue round mug"
