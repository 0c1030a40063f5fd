#!/usr/bin/env bash
# One study as a Slurm job array: task I runs shard I of N (deploy/cluster/run-shard.sh, i.e.
# `silodyn run STUDY --shard I/N -o OUTDIR/<study>.shard-I-of-N.h5`). N is the array size.
#
#   jobid=$(sbatch --parsable deploy/slurm/study-array.sbatch studies/paper_braking.json results/paper_braking)
#   sbatch --dependency=afterok:$jobid deploy/slurm/merge.sbatch results/paper_braking 4 results/paper-braking.h5
#
# afterok starts the merge once every task exited 0. A task exits 0 when its shard file is
# written, also when some of its cases failed (they are in the file with their message, as in a
# single run); it exits non-zero when it was interrupted (time limit, preemption: cancelled
# cases) or wrote nothing, and then the merge never starts (squeue: DependencyNeverSatisfied).
# Rerun just that task, passing the count (a one-task array has SLURM_ARRAY_TASK_COUNT=1):
#   sbatch --array=3 deploy/slurm/study-array.sbatch studies/paper_braking.json results/paper_braking 4
# then submit the merge again (scancel the stuck one).
#
# Another shard count: --array=1-N here (or `sbatch --array=1-N ...`, which overrides it) and N
# in the merge. The array must start at 1 (task ids are the 1-based shard index; run-shard.sh
# refuses anything outside 1..N). Throttling (--array=1-16%4) is fine.
#
#SBATCH --job-name=silodyn-study
#SBATCH --array=1-4
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --mem-per-cpu=2G
#SBATCH --time=04:00:00
#SBATCH --output=silodyn-study-%A_%a.out
# The job runs in the directory sbatch was called from: relative STUDY and OUTDIR paths work.
set -euo pipefail

if [ $# -lt 2 ] || [ $# -gt 3 ]; then
  echo "usage: sbatch [--array=1-N] study-array.sbatch STUDY.json OUTDIR [COUNT]" >&2
  exit 2
fi

# Slurm runs a copy of this script from its spool directory: find the shard script by path.
# An installed silodyn has it in /usr/share/silodyn/cluster; a checkout in deploy/cluster.
cluster="${SILODYN_CLUSTER_DIR:-}"
if [ -z "$cluster" ]; then
  for d in /usr/share/silodyn/cluster /usr/local/share/silodyn/cluster "${SLURM_SUBMIT_DIR:-.}/deploy/cluster"; do
    if [ -x "$d/run-shard.sh" ]; then cluster="$d"; break; fi
  done
fi
[ -n "$cluster" ] || { echo "study-array.sbatch: run-shard.sh not found; set SILODYN_CLUSTER_DIR" >&2; exit 2; }

# Settled beds: one cache directory per task index, next to the shards. Tasks of one study
# settle the same beds at the same time; separate directories keep their writes apart, and a
# rerun of an index finds its beds again.
export SILODYN_CACHE_DIR="${SILODYN_CACHE_DIR:-$2/beds/task-${SLURM_ARRAY_TASK_ID:-0}}"
mkdir -p "$SILODYN_CACHE_DIR"

# HDF5's file locks fail on some shared filesystems (NFS, Lustre without flock); every file
# here has one writer (a temporary name, then renamed), so they are not needed.
export HDF5_USE_FILE_LOCKING="${HDF5_USE_FILE_LOCKING:-FALSE}"

# Threads: run-shard.sh passes SLURM_CPUS_PER_TASK as --threads.
exec "$cluster/run-shard.sh" "$@"
