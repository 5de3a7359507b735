#!/bin/bash
# Submits a sharded run and its merge: scripts/slurm/submit.sh generate|evaluate N <flags>
#   N array tasks of generate.sbatch / evaluate.sbatch, then merge.sbatch once all of them succeeded
#   (afterok). Extra sbatch options for every job: SBATCH_OPTS="--partition=cpu --time=4:00:00".
# Prints the two job ids ("array <id>" and "merge <id>").
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
what=${1:?usage: submit.sh generate|evaluate N <flags>}
shards=${2:?usage: submit.sh generate|evaluate N <flags>}
shift 2
case "$what" in generate | evaluate) ;; *) echo "submit.sh: generate or evaluate, got '$what'" >&2; exit 2 ;; esac
if ! [[ "$shards" =~ ^[1-9][0-9]*$ ]]; then
  echo "submit.sh: N must be a whole number >= 1, got '$shards'" >&2
  exit 2
fi
# shellcheck disable=SC2086
array=$(sbatch --parsable ${SBATCH_OPTS:-} --array=0-$((shards - 1)) "$here/$what.sbatch" "$shards" "$@")
# shellcheck disable=SC2086
merge=$(sbatch --parsable ${SBATCH_OPTS:-} --dependency=afterok:"$array" "$here/merge.sbatch" "$what" "$@")
echo "array $array"
echo "merge $merge"
