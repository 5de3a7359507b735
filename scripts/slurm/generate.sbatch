#!/bin/bash
# One shard of a sharded generation: sbatch --array=0-<N-1> scripts/slurm/generate.sbatch N <erra-generate flags>
# Shard i of N writes the parts whose number is i mod N under the shared --root; it never merges (merge.sbatch
# does, once every shard is done). A requeued or resubmitted shard (sbatch --array=i ... N <flags>) resumes from
# its committed parts. A shard index outside [0, N) or flags that differ from the run on disk are refused
# before anything is written.
#SBATCH --job-name=erra-generate
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --requeue
set -euo pipefail
shards=${1:?usage: sbatch --array=0-<N-1> generate.sbatch N <erra-generate flags>}
shift
index=${SLURM_ARRAY_TASK_ID:?generate.sbatch runs as an array task: sbatch --array=0-$((shards - 1)) ...}
exec erra-generate "$@" --num-shards "$shards" --shard-index "$index" --resume --progress false
