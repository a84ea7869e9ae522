#!/bin/bash
# One shard of a `tog eval` run per Slurm array task (docs/cluster.md).
#
# Submit through submit.sh, which sets --array=1-$SHARDS and queues the merge
# after it; or by hand, exporting the variables below first:
#   sbatch --array=1-8 tools/slurm/eval_array.sbatch
#
# Array task K runs `tog eval --shard K/N` (shards are 1-based, so the array
# is 1-N) into $RUN.shards/K. A requeued or re-submitted task resumes from the
# records its shard already has, since `tog eval` is resumable.
#
# Environment (sbatch passes on the submitting shell's environment):
#   SPLIT          split directory, e.g. td_tog/test_category          (required)
#   KB_TD_TOG      TD-TOG reference annotations, the knowledge base    (required)
#   RUN            merged run directory, e.g. runs/binary-tog          (required)
#   FRAMEWORK      preset for --framework                 (default: binary-tog)
#   SHARDS         N, the number of shards        (default: the array's size)
#   TOG            the tog binary                               (default: tog)
#   TOG_EVAL_ARGS  further `tog eval` flags, split on spaces (e.g.
#                  "--segmenter sam --recognizer clip"); no quoting inside
#   TOG_SCORE_ARGS scoring flags (--tasks FILE, --split-kind, …), given to the
#                  shards and to the merge alike, split on spaces
#   TOG_WEIGHTS_DIR  read by tog itself, as on the command line's --weights-dir
#
#SBATCH --job-name=tog-eval
#SBATCH --array=1-8
#SBATCH --cpus-per-task=8
#SBATCH --mem=24G
#SBATCH --time=12:00:00
#SBATCH --output=%x-%A_%a.out

set -euo pipefail

: "${SPLIT:?set SPLIT to the split directory}"
: "${KB_TD_TOG:?set KB_TD_TOG to the TD-TOG reference annotations}"
: "${RUN:?set RUN to the merged run directory}"
: "${SLURM_ARRAY_TASK_ID:?run this as a Slurm array job (sbatch --array=1-N)}"
if [ "${SLURM_ARRAY_TASK_MIN:-1}" != 1 ]; then
    echo "error: shards are 1-based: submit with --array=1-N, not ${SLURM_ARRAY_TASK_MIN}-…" >&2
    exit 2
fi
SHARDS="${SHARDS:-${SLURM_ARRAY_TASK_COUNT:?set SHARDS to the number of shards}}"
FRAMEWORK="${FRAMEWORK:-binary-tog}"
TOG="${TOG:-tog}"
read -r -a extra <<<"${TOG_EVAL_ARGS:-}"
read -r -a scoring <<<"${TOG_SCORE_ARGS:-}"

K="$SLURM_ARRAY_TASK_ID"
mkdir -p "$RUN.shards"
"$TOG" --threads "${SLURM_CPUS_PER_TASK:-1}" eval --split "$SPLIT" --framework "$FRAMEWORK" --kb-td-tog "$KB_TD_TOG" \
    --out "$RUN.shards/$K" --shard "$K/$SHARDS" "${extra[@]}" "${scoring[@]}"
