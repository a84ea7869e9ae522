#!/usr/bin/env bash
# Timing (not a test) of the paper's three frameworks with full-size networks
# holding random weights (speed does not depend on the values): for each of
# Binary-TOG, OS-TOG and Standard-TOG, served by `tog serve` (JSON Lines):
# the networks' load time, the cold time per scene (a request with a new
# image: segmentation, SSF, crops, recognition features and its first
# question), the time per further question on the same scene, the per-stage
# split of each (the answers' `timings`) and the server's peak RSS.
#
# Networks (all full size, random, written by the tog-engine example
# `random_checkpoints`): SAM ($SAM_MODEL, ViT-L by default), CLIP ViT-B/32,
# DINO ViT-S/8 (AffCorrs), ResNet-50 (N-net), a ResNet-50 classifier over the
# dataset's categories, Mask R-CNN R50-FPN over its affordances, S²A-Net
# R50-FPN le135 (one class) as the grasp stage of all three, as in the paper.
# Scenes: a mini TD-TOG-format dataset (`tog dataset mini`) at 640×480;
# questions: its trials (the evaluator's enumeration, via an oracle run).
#
# Random weights are not trained ones, so two settings make the later stages
# do their work: SAM's quality filters are off and SSF's area bounds are
# opened (random masks would all be filtered out), and AffCorrs takes the
# chosen segment as the target's foreground (random DINO attention gives no
# saliency). The tables give each answer's segment counts (raw / after SSF)
# and candidate count, so what ran is visible.
#
# Usage (from anywhere in a clone): tools/bench/frameworks_timing.sh
# Environment (defaults in brackets):
#   OUT [target/frameworks_timing]  work directory: random/ (checkpoints), mini/, logs, results.md
#   BIN [built here]                a tog binary; default: cargo build --release, then $CARGO_TARGET_DIR/release/tog
#   CARGO_TARGET_DIR [target]       cargo's target directory
#   FRAMEWORKS ["binary-tog os-tog standard-tog"]
#   SCENES [2]  QUERIES [3]         new scenes per framework; further questions per scene
#   SAM_MODEL [vit-l]               vit-b | vit-l (the paper's)
#   POINTS [32]                     SAM points per side (segment-anything's default)
#   WIDTH [640]  HEIGHT [480]       scene size (TD-TOG's)
#   THREADS []                      tog --threads (default: all cores)
#   REUSE [1]                       keep checkpoints already in $OUT/random (0: write them again)
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$PWD
OUT=${OUT:-target/frameworks_timing}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-target}
FRAMEWORKS=${FRAMEWORKS:-binary-tog os-tog standard-tog}
SCENES=${SCENES:-2} QUERIES=${QUERIES:-3}
SAM_MODEL=${SAM_MODEL:-vit-l} POINTS=${POINTS:-32}
WIDTH=${WIDTH:-640} HEIGHT=${HEIGHT:-480}
THREADS=${THREADS:-} REUSE=${REUSE:-1}
PYTHON=${PYTHON:-python3}
case "$SAM_MODEL" in vit-b|vit-l) ;; *) echo "SAM_MODEL=$SAM_MODEL: random_checkpoints writes vit-b or vit-l" >&2; exit 2 ;; esac
command -v jq >/dev/null || { echo "this script needs jq (class lists from the dataset's JSON)" >&2; exit 2; }
command -v "$PYTHON" >/dev/null || { echo "this script needs python3 (standard library only) for its driver" >&2; exit 2; }
mkdir -p "$OUT/logs"
OUT=$(cd "$OUT" && pwd)

echo "== build (release)" >&2
# One cargo call for both, so that the dependencies are built once with one feature set.
if [ -z "${BIN:-}" ]; then
    cargo build --release --locked -q -p tog-engine --example random_checkpoints -p tog --bin tog
    BIN=$CARGO_TARGET_DIR/release/tog
else
    cargo build --release --locked -q -p tog-engine --example random_checkpoints
fi
BIN=$(cd "$(dirname "$BIN")" && pwd)/$(basename "$BIN")
GEN=$CARGO_TARGET_DIR/release/examples/random_checkpoints
tog() { if [ -n "$THREADS" ]; then "$BIN" --threads "$THREADS" "$@"; else "$BIN" "$@"; fi; }

echo "== dataset: $SCENES scenes at ${WIDTH}x$HEIGHT" >&2
rm -rf "$OUT/mini" "$OUT/oracle"
tog dataset mini "$OUT/mini" --scenes "$SCENES" --seed 0 --width "$WIDTH" --height "$HEIGHT" >&2
SPLIT=$OUT/mini/test_category
KB=$OUT/mini/reference/annotations.json
# The trials (scene, object, task) as the evaluator enumerates them.
tog eval --split "$SPLIT" --pipeline oracle --out "$OUT/oracle" >/dev/null 2>&1
# The classifier's classes: the dataset's categories; the affordance
# detector's: its affordances (foreground, in label order).
jq -r '[.categories[].supercategory] | unique | .[]' "$KB" >"$OUT/classes.txt"
jq -r '.affordances | sort_by(.id) | .[].name' "$KB" >"$OUT/affordances.txt"
N_CLASSES=$(wc -l <"$OUT/classes.txt")
N_AFF=$(($(wc -l <"$OUT/affordances.txt") + 1))

R=$OUT/random
SAM=$R/sam_${SAM_MODEL/-/_}_random.safetensors
DINO=$R/dino_vits8_random.safetensors
NNET=$R/resnet50_random.safetensors
CLS=$R/resnet50_classifier_${N_CLASSES}_random.safetensors
MRCNN=$R/maskrcnn_r50_fpn_${N_AFF}_random.safetensors
S2A=$R/s2anet_r50_fpn_le135_random.safetensors
NEEDED=("$SAM" "$R/clip/model.safetensors" "$DINO" "$NNET" "$CLS" "$MRCNN" "$S2A")
missing=0
for f in "${NEEDED[@]}"; do [ -s "$f" ] || missing=1; done
if [ "$REUSE" != 1 ] || [ $missing = 1 ]; then
    echo "== random full-size checkpoints into $R" >&2
    "$GEN" "$R" "$SAM_MODEL" dino-vits8 resnet50 "classifier:$N_CLASSES" "maskrcnn:$N_AFF" s2anet >&2
fi
for f in "${NEEDED[@]}"; do
    if [ ! -s "$f" ]; then
        echo "error: no full-size random checkpoint $f: the timing of the framework that needs it cannot be made" >&2
        exit 1
    fi
done

# SSF's area bounds opened (random masks), everything else the paper's.
echo "{\"ssf\": {\"min_area\": 0, \"max_area\": $((WIDTH * HEIGHT + 1))}}" >"$OUT/pipeline.json"
COMMON=(serve --kb-td-tog "$KB" --sam-model "$SAM_MODEL" --sam-checkpoint "$SAM"
    --sam-points-per-side "$POINTS" --sam-pred-iou-thresh 0 --sam-stability-score-thresh 0
    --pipeline-config "$OUT/pipeline.json" --grasps s2anet --s2anet-checkpoint "$S2A")
AFFCORRS=(--affordance affcorrs --dino-checkpoint "$DINO" --affcorrs-foreground segment)
[ -n "$THREADS" ] && COMMON=(--threads "$THREADS" "${COMMON[@]}")

RESULTS=$OUT/results.md
{
    echo "# Frameworks timing: $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown), $(date -u +%Y-%m-%dT%H:%MZ)"
    echo
    echo "SAM $SAM_MODEL at ${POINTS}² points, scenes ${WIDTH}x$HEIGHT, $SCENES scenes × (1 + $QUERIES) questions per framework, threads ${THREADS:-all}, binary $BIN."
    echo "All networks full size with random weights ($R). Peak RSS: the server's VmHWM."
    echo
} >"$RESULTS"
for fw in $FRAMEWORKS; do
    case "$fw" in
        binary-tog) FLAGS=(--framework binary-tog --weights-dir "$R/clip" "${AFFCORRS[@]}") ;;
        os-tog) FLAGS=(--framework os-tog --nnet-checkpoint "$NNET" "${AFFCORRS[@]}") ;;
        standard-tog) FLAGS=(--framework standard-tog --classifier-checkpoint "$CLS" --classes "$OUT/classes.txt"
            --maskrcnn-checkpoint "$MRCNN" --maskrcnn-classes "$OUT/affordances.txt") ;;
        *) echo "unknown framework $fw" >&2; exit 2 ;;
    esac
    echo "== $fw" >&2
    (cd "$ROOT/tools/bench" && "$PYTHON" frameworks_timing.py "$fw" "$SPLIT" "$OUT/oracle/predictions.jsonl" \
        "$SCENES" "$QUERIES" "$OUT/logs/$fw.stderr" "$OUT/$fw.json" -- "$BIN" "${COMMON[@]}" "${FLAGS[@]}") \
        | tee -a "$RESULTS"
done
echo "results: $RESULTS (per framework: $OUT/<framework>.json, server logs in $OUT/logs/)" >&2
