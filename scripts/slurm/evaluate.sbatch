#!/bin/bash
# One shard of a sharded evaluation: sbatch --array=0-<N-1> scripts/slurm/evaluate.sbatch N <erra-eval flags>
# Shard i of N runs trials i, i + N, ... of the evaluation into its own ledger under the shared --out
# (shards/trials-<i>-of-<N>.jsonl); it writes no report (merge.sbatch does). A requeued or resubmitted shard
# skips the trials its ledger already holds. A shard index outside [0, N) or flags that differ from the run
# in --out are refused before any trial runs.
#SBATCH --job-name=erra-evaluate
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --requeue
set -euo pipefail
shards=${1:?usage: sbatch --array=0-<N-1> evaluate.sbatch N <erra-eval flags>}
shift
index=${SLURM_ARRAY_TASK_ID:?evaluate.sbatch runs as an array task: sbatch --array=0-$((shards - 1)) ...}
export HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}  # models by repo id from the shared HF_HUB_CACHE
exec erra-eval "$@" --num-shards "$shards" --shard-index "$index"
