#!/bin/bash
# Queues a sharded `tog eval` on Slurm: an array of SHARDS tasks
# (eval_array.sbatch) and, after all of them succeed, the merge and report
# (merge.sbatch). See docs/cluster.md.
#
#   SPLIT=td_tog/test_category KB_TD_TOG=td_tog/reference/annotations.json \
#   RUN=runs/binary-tog SHARDS=8 tools/slurm/submit.sh
#
# Any other sbatch options (partition, account, …) go in SBATCH_ARGS, split on
# spaces; each script's #SBATCH lines give the resources per task.
set -euo pipefail

: "${SPLIT:?set SPLIT to the split directory}"
: "${KB_TD_TOG:?set KB_TD_TOG to the TD-TOG reference annotations}"
: "${RUN:?set RUN to the merged run directory}"
: "${SHARDS:?set SHARDS to the number of shards}"
export SPLIT KB_TD_TOG RUN SHARDS
here="$(cd "$(dirname "$0")" && pwd)"
read -r -a opts <<<"${SBATCH_ARGS:-}"

# --parsable prints "jobid" or "jobid;cluster".
array=$(sbatch --parsable "${opts[@]}" --array="1-$SHARDS" "$here/eval_array.sbatch")
array="${array%%;*}"
merge=$(sbatch --parsable "${opts[@]}" --dependency="afterok:$array" "$here/merge.sbatch")
merge="${merge%%;*}"
echo "shards: job $array (tasks 1-$SHARDS) → $RUN.shards/K"
echo "merge + report: job $merge (after all shards succeed) → $RUN, $RUN.report"
