#!/usr/bin/env bash
# Merge the shards of a study-array.sbatch run (deploy/cluster/merge-shards.sh, i.e. `silodyn
# merge`): submit it with a dependency on the array job.
#
#   jobid=$(sbatch --parsable deploy/slurm/study-array.sbatch studies/paper_braking.json results/paper_braking)
#   sbatch --dependency=afterok:$jobid deploy/slurm/merge.sbatch results/paper_braking 4 results/paper-braking.h5
#
# Exit code as for a single `silodyn run`: 0 every case ok, 1 some case failed or was cancelled
# (the merged file is written and says which; the job shows FAILED), 2 missing shards (listed in
# the output) or shards that do not belong together. The summary table is in the job's output.
#
#SBATCH --job-name=silodyn-merge
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=00:30:00
#SBATCH --output=silodyn-merge-%j.out
set -euo pipefail

if [ $# -lt 3 ] || [ $# -gt 4 ]; then
  echo "usage: sbatch [--dependency=afterok:JOBID] merge.sbatch OUTDIR COUNT OUT.h5 [STUDY]" >&2
  exit 2
fi

cluster="${SILODYN_CLUSTER_DIR:-}"
if [ -z "$cluster" ]; then
  for d in /usr/share/silodyn/cluster /usr/local/share/silodyn/cluster "${SLURM_SUBMIT_DIR:-.}/deploy/cluster"; do
    if [ -x "$d/merge-shards.sh" ]; then cluster="$d"; break; fi
  done
fi
[ -n "$cluster" ] || { echo "merge.sbatch: merge-shards.sh not found; set SILODYN_CLUSTER_DIR" >&2; exit 2; }

# HDF5's file locks fail on some shared filesystems (NFS, Lustre without flock); every file
# here has one writer (a temporary name, then renamed), so they are not needed.
export HDF5_USE_FILE_LOCKING="${HDF5_USE_FILE_LOCKING:-FALSE}"

exec "$cluster/merge-shards.sh" "$@"
