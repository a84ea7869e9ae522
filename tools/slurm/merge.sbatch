#!/bin/bash
# Joins the shards of eval_array.sbatch into one run and writes the report
# (docs/cluster.md). submit.sh queues it with --dependency=afterok:<array job>,
# so it starts only when every shard has succeeded.
#
# Environment: SPLIT, RUN, SHARDS (required), TOG (default: tog), and
# TOG_SCORE_ARGS (the scoring flags the shards were given, split on spaces).
# Writes $RUN (predictions.jsonl, timings.jsonl, report.json, report.md,
# framework.json, fingerprint.json: the same files as one unsharded run) and
# $RUN.report (the paper's tables and the TOG accuracy chart of `tog report`).
#
#SBATCH --job-name=tog-eval-merge
#SBATCH --cpus-per-task=1
#SBATCH --mem=8G
#SBATCH --time=01:00:00
#SBATCH --output=%x-%j.out

set -euo pipefail

: "${SPLIT:?set SPLIT to the split directory}"
: "${RUN:?set RUN to the merged run directory}"
: "${SHARDS:?set SHARDS to the number of shards}"
TOG="${TOG:-tog}"
read -r -a scoring <<<"${TOG_SCORE_ARGS:-}"

parts=()
for ((k = 1; k <= SHARDS; k++)); do
    parts+=("$RUN.shards/$k")
done
"$TOG" eval merge --split "$SPLIT" --out "$RUN" "${scoring[@]}" "${parts[@]}"
"$TOG" report "$RUN" --out "$RUN.report"
