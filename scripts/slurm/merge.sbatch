#!/bin/bash
# The merge after a sharded run: sbatch --dependency=afterok:<array job> scripts/slurm/merge.sbatch
#   generate|evaluate <the array's flags>
# The same command without shard flags: it reads every shard's output, runs whatever a lost shard left
# missing and writes the datasets (generate) or the one report (evaluate), equal to an unsharded run's.
#SBATCH --job-name=erra-merge
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
set -euo pipefail
what=${1:?usage: merge.sbatch generate|evaluate <flags>}
shift
case "$what" in
  generate) exec erra-generate "$@" --resume --progress false ;;
  evaluate) export HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}; exec erra-eval "$@" ;;
  *) echo "merge.sbatch: the first argument is generate or evaluate, got '$what'" >&2; exit 2 ;;
esac
