# Sourced by tools/check_static_cpus.sh and tools/check_static_aarch64.sh: the
# queries a static binary is checked with, and how two runs' records compare.
# Needs `jq`. Expects to run from the repository root.
#
# Each case is an argument list for `tog`:
#  demo          the demo query (given segments, the mean-colour recognizer; no network)
#  nets          tiny SAM + tiny CLIP, the demo's aligned-transfer affordance
#  binary-tog    the paper's Binary-TOG on tiny checkpoints: SAM → CLIP → AffCorrs
#                (tiny DINO, dense CRF) → S²A-Net grasps
#  os-tog        OS-TOG: SAM → N-net (tiny ResNet) → AffCorrs → S²A-Net
#  standard-tog  Standard-TOG: SAM → ResNet classifier → Mask R-CNN → S²A-Net
# `case_args NAME SCRATCH` sets the array ARGS (SCRATCH holds settings files).

FIX=tests/fixtures

# `need_tools QEMU WHAT`: fails, naming the package, without the emulator QEMU or jq.
need_tools() {
    command -v "$1" >/dev/null || {
        echo "error: $2 needs $1: apt-get install qemu-user (or run CI with TOG_CI_SKIP_STATIC=1 to skip it explicitly)" >&2
        exit 1
    }
    command -v jq >/dev/null || { echo "error: the comparison needs jq: apt-get install jq" >&2; exit 1; }
}

# `need_static BIN PATTERN LABEL`: fails unless `file` says BIN matches PATTERN
# (a glob) and is statically linked.
need_static() {
    local desc
    desc=$(file -L "$1")
    case "$desc" in
        $2*"statically linked"*|$2*"static-pie linked"*) echo "ok   $3: $desc" ;;
        *) echo "FAIL $1 is not a statically linked ${3#static } executable: $desc" >&2; exit 1 ;;
    esac
}

case_args() {
    local name="$1" scratch="$2"
    local sam=(--sam-checkpoint "$FIX/sam/tiny_sam.safetensors" --sam-config "$FIX/sam/tiny_sam_config.json"
               --sam-points-per-side 8)
    local s2a=(--s2anet-checkpoint "$FIX/s2anet/tiny.pth" --s2anet-config "$FIX/s2anet/tiny.json")
    # AffCorrs at load size 128 with fewer clusters: seconds, even emulated.
    echo '{"load_size": 128, "matching": {"n_kq": 5, "n_kt": 20, "n_kt_bg": 10}}' > "$scratch/affcorrs.json"
    local aff=(--dino-checkpoint "$FIX/affcorrs/whole/dino.safetensors" --dino-config "$FIX/affcorrs/whole/config.json"
               --affcorrs-config "$scratch/affcorrs.json")
    local base=(predict --image examples/demo/scene.png --kb examples/demo/kb)
    case "$name" in
        demo) ARGS=("${base[@]}" --segments examples/demo/segments --recognizer mean-colour
                    --query hammer_01:handover --query hammer_01:hitting --query mug_01:handover) ;;
        nets) ARGS=("${base[@]}" --segmenter sam "${sam[@]}" --recognizer clip --weights-dir "$FIX/clip/tiny"
                    --affordance aligned-transfer --query hammer_01:handover --query mug_01:handover) ;;
        binary-tog) ARGS=("${base[@]}" --framework binary-tog "${sam[@]}" --weights-dir "$FIX/clip/tiny"
                          "${aff[@]}" "${s2a[@]}" --query hammer_01:handover) ;;
        os-tog) ARGS=("${base[@]}" --framework os-tog "${sam[@]}" --nnet-checkpoint "$FIX/resnet/bottleneck_os_tog.pth"
                      --key-map os-tog --resnet-arch "$FIX/resnet/bottleneck.json" "${aff[@]}" "${s2a[@]}"
                      --query mug_01:handover) ;;
        standard-tog)
            # Five classes for the tiny classifier's five outputs, three affordances for Mask R-CNN's.
            printf 'hammer\nspoon\nspatula\nscrewdriver\npeeler\n' > "$scratch/classes.txt"
            printf 'blade\ngrasp\nhead\n' > "$scratch/affordances.txt"
            ARGS=("${base[@]}" --framework standard-tog "${sam[@]}" --classifier-checkpoint "$FIX/resnet/bottleneck.pth"
                  --classes "$scratch/classes.txt" --resnet-arch "$FIX/resnet/bottleneck.json"
                  --maskrcnn-checkpoint "$FIX/maskrcnn/model_legacy.pth" --maskrcnn-config "$FIX/maskrcnn/config.json"
                  --maskrcnn-classes "$scratch/affordances.txt" --maskrcnn-min-score 0.0 "${s2a[@]}"
                  --query hammer_01:handover) ;;
        *) echo "error: no static-check case '$name'" >&2; return 1 ;;
    esac
}

# The records without their wall times.
untimed() { sed -E 's/"timings":\{[^}]*\},?//'; }

# Prints the largest recognition-score difference (and, when $3 > 0, the
# largest relative task-region area difference) when the records of $1 and $2
# are equal except for recognition scores within the encoder parity tier
# (1e-4 abs + 1e-3 rel) and task-region areas within $3 relative (default 0:
# equal; Mask R-CNN's pasted-mask tier, IoU ≥ 0.99, allows 0.01); fails otherwise.
within_tier() {
    local area_rel="${3:-0}"
    local defs='
        def scores: [(.summary.recognition.scores // [])[], (.summary.recognition.score // empty),
                     (.summary.recognition.margin // empty)];
        def area: (.summary.task_region_area // 0);
        def rest: del(.summary.recognition.scores, .summary.recognition.score, .summary.recognition.margin,
                      .summary.task_region_area);
        def area_diff($x; $y): if $x == $y then 0 else (($x - $y) | fabs) / ([$x, $y] | max) end;'
    jq -e -n --slurpfile a "$1" --slurpfile b "$2" --argjson tol "$area_rel" "$defs"'
        ($a | length) == ($b | length) and ($a | length) > 0
        and ([range(0; $a | length)] | all(. as $i | ($a[$i] | rest) == ($b[$i] | rest)
            and area_diff($a[$i] | area; $b[$i] | area) <= $tol
            and ($a[$i] | scores | length) == ($b[$i] | scores | length)
            and ([$a[$i] | scores, ($b[$i] | scores)] | transpose
                 | all(((.[0] - .[1]) | fabs) <= 1e-4 + 1e-3 * (.[0] | fabs)))))' >/dev/null || return 1
    jq -r -n --slurpfile a "$1" --slurpfile b "$2" --argjson tol "$area_rel" "$defs"'
        ([range(0; $a | length) as $i | [$a[$i] | scores, ($b[$i] | scores)]
          | transpose[] | ((.[0] - .[1]) | fabs)] | max // 0) as $s
        | ([range(0; $a | length) as $i | area_diff($a[$i] | area; $b[$i] | area)] | max // 0) as $r
        | if $tol > 0 then "largest score difference \($s), largest task-region area difference \($r * 100)%"
          else "largest score difference \($s)" end'
}
