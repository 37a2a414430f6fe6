#!/usr/bin/env bash
# pedigree workers as a Slurm batch job: one `pedigree worker` per array task,
# each asking the run's manager for jobs until the run is complete.
#
# `pedigree evolve|sweep --slurm` submits this very script (it is built into
# the binary) with the run's options. To add workers by hand to a run whose
# manager is already listening (docs/cluster.md):
#
#   sbatch --array=0-3 --cpus-per-task=4 launch/slurm-worker.sbatch \
#       --run quickstart --connect tls/login1:7447 \
#       --credentials "$PWD/runs/quickstart/credentials/worker"
#
# Everything after the script's name is passed to `pedigree worker` as it is
# (`pedigree worker --help`), except `--id`, which is the Slurm task's own
# (`slurm-<array job>_<task>`, so the manager's and Slurm's views match).
#
# The environment at submission reaches the job (sbatch's --export=ALL):
#   PEDIGREE_BIN          the pedigree binary (default: `pedigree` on PATH);
#                         source launch/env first for torch's libraries
#   PEDIGREE_WORKERS_DIR  where workers keep their folders (blob cache, job
#                         folders): <dir>/slurm-<job>_<task>; default
#                         runs/<run>/workers/ under the submission's folder
#
# scancel, a time limit or preemption sends the worker SIGTERM: it gives its
# job back to the manager, which hands it to another worker; SIGKILL (after
# Slurm's KillWait) ends the lease just the same, a little later.
#SBATCH --job-name=pedigree-worker
#SBATCH --cpus-per-task=2
#SBATCH --output=pedigree-worker-%A_%a.log
set -euo pipefail
task="${SLURM_ARRAY_JOB_ID:-${SLURM_JOB_ID:?not running under Slurm}}_${SLURM_ARRAY_TASK_ID:-0}"
id="slurm-$task"
dir=()
if [ -n "${PEDIGREE_WORKERS_DIR:-}" ]; then
    dir=(--dir "$PEDIGREE_WORKERS_DIR/$id")
fi
echo "slurm-worker: task $task on $(hostname -s), worker $id" >&2
# exec: Slurm's signals reach the worker itself, not a shell that ignores them.
exec "${PEDIGREE_BIN:-pedigree}" worker --id "$id" "${dir[@]}" "$@"
