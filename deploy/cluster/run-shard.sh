#!/usr/bin/env bash
# One shard of a study: the one command a cluster task (Slurm array task, Kubernetes Indexed Job
# pod, or any loop) runs.
#
#   run-shard.sh STUDY.json OUTDIR [COUNT] [-- extra `silodyn run` options]
#
# Runs   silodyn run STUDY.json --shard I/N -o OUTDIR/<study>.shard-I-of-N.h5 --progress json
# where <study> is the study file's name without .json. The shard file is exactly what the same
# command gives on a laptop; deploy/cluster/merge-shards.sh (silodyn merge) joins the N files
# into the file a single `silodyn run STUDY.json` gives.
#
# The shard index I (1-based) is the first of these that is set:
#   SLURM_ARRAY_TASK_ID    1-based   (sbatch --array=1-N)
#   JOB_COMPLETION_INDEX   0-based   (Kubernetes Job with completionMode: Indexed), I = index + 1
#   SHARD_INDEX            1-based   (anything else: a shell loop, another scheduler)
# The shard count N is the first of: the COUNT argument, SLURM_ARRAY_TASK_COUNT, SHARD_COUNT.
# No index, no count, or I outside 1..N: exit 2 with a message naming the variable.
#
# Environment: SILODYN_BIN (default: `silodyn` on PATH); SILODYN_THREADS, else
# SLURM_CPUS_PER_TASK, becomes --threads (without either silodyn uses every core it sees, which
# in a container with a CPU limit is the node's, not the limit); SILODYN_CACHE_DIR (the
# settled-bed cache, see silodyn run --cache-dir).
#
# Exit code: 0 the shard file is written and no case in it was cancelled (cases that failed are
# recorded in the file with their message, as a single run records them, and the merge keeps
# them: a deterministic failure is a result, rerunning the task would only fail again, and a
# scheduler's "only if every task succeeded" dependency must still start the merge);
# 1 no shard file, or the run was interrupted (cancelled cases: rerun this index);
# 2 invalid input (study, index, count, options).
set -euo pipefail

prog="run-shard.sh"
die() { echo "$prog: $*" >&2; exit 2; }
usage="usage: $prog STUDY.json OUTDIR [COUNT] [-- silodyn run options]"

args=()
extra=()
while [ $# -gt 0 ]; do
  if [ "$1" = "--" ]; then
    shift
    extra=("$@")
    break
  fi
  args+=("$1")
  shift
done
if [ ${#args[@]} -lt 2 ] || [ ${#args[@]} -gt 3 ]; then die "$usage"; fi
study="${args[0]}"
outdir="${args[1]}"
count_arg="${args[2]:-}"

# at most 9 digits, as silodyn's --shard takes them (bash arithmetic wraps at 2^63 silently)
is_int() { [[ "$1" =~ ^[0-9]{1,9}$ ]]; }

# --- the shard index (1-based) and where it came from
if [ -n "${SLURM_ARRAY_TASK_ID:-}" ]; then
  src="SLURM_ARRAY_TASK_ID"
  is_int "$SLURM_ARRAY_TASK_ID" || die "SLURM_ARRAY_TASK_ID=\"$SLURM_ARRAY_TASK_ID\" is not a whole number of at most 9 digits"
  index=$((10#$SLURM_ARRAY_TASK_ID))
elif [ -n "${JOB_COMPLETION_INDEX:-}" ]; then
  src="JOB_COMPLETION_INDEX"
  is_int "$JOB_COMPLETION_INDEX" || die "JOB_COMPLETION_INDEX=\"$JOB_COMPLETION_INDEX\" is not a whole number of at most 9 digits"
  index=$((10#$JOB_COMPLETION_INDEX + 1))
elif [ -n "${SHARD_INDEX:-}" ]; then
  src="SHARD_INDEX"
  is_int "$SHARD_INDEX" || die "SHARD_INDEX=\"$SHARD_INDEX\" is not a whole number of at most 9 digits"
  index=$((10#$SHARD_INDEX))
else
  die "no shard index: set SLURM_ARRAY_TASK_ID (1-based, sbatch --array=1-N), JOB_COMPLETION_INDEX (0-based, Kubernetes Indexed Job) or SHARD_INDEX (1-based)"
fi

# --- the shard count
if [ -n "$count_arg" ]; then
  csrc="the COUNT argument"
  count="$count_arg"
elif [ -n "${SLURM_ARRAY_TASK_COUNT:-}" ]; then
  csrc="SLURM_ARRAY_TASK_COUNT"
  count="$SLURM_ARRAY_TASK_COUNT"
elif [ -n "${SHARD_COUNT:-}" ]; then
  csrc="SHARD_COUNT"
  count="$SHARD_COUNT"
else
  die "no shard count: pass COUNT ($usage) or set SLURM_ARRAY_TASK_COUNT (set by sbatch --array) or SHARD_COUNT"
fi
is_int "$count" || die "shard count from $csrc is \"$count\", not a whole number of at most 9 digits"
count=$((10#$count))
[ "$count" -ge 1 ] || die "shard count from $csrc is $count (allowed: 1 or more)"

if [ "$index" -lt 1 ] || [ "$index" -gt "$count" ]; then
  case "$src" in
    JOB_COMPLETION_INDEX) shown="JOB_COMPLETION_INDEX=$JOB_COMPLETION_INDEX (0-based: allowed 0..$((count - 1)))" ;;
    SLURM_ARRAY_TASK_ID) shown="SLURM_ARRAY_TASK_ID=$SLURM_ARRAY_TASK_ID (1-based: allowed 1..$count; submit with --array=1-$count)" ;;
    *) shown="SHARD_INDEX=$SHARD_INDEX (1-based: allowed 1..$count)" ;;
  esac
  die "shard index out of range: $shown for a shard count of $count from $csrc"
fi

# --- inputs and the binary
[ -f "$study" ] || die "study file $study does not exist"
[ -d "$outdir" ] || mkdir -p "$outdir" 2>/dev/null || die "cannot create the output directory $outdir"
bin="${SILODYN_BIN:-silodyn}"
command -v "$bin" >/dev/null 2>&1 || die "silodyn executable \"$bin\" not found (set SILODYN_BIN or put silodyn on PATH)"

name="$(basename "$study")"
name="${name%.json}"
out="$outdir/$name.shard-$index-of-$count.h5"

threads=()
if [ -n "${SILODYN_THREADS:-}" ]; then
  threads=(--threads "$SILODYN_THREADS")
elif [ -n "${SLURM_CPUS_PER_TASK:-}" ]; then
  threads=(--threads "$SLURM_CPUS_PER_TASK")
fi

echo "$prog: shard $index of $count (index from $src, count from $csrc) -> $out" >&2
# silodyn runs as a child that gets the signals this script gets: SIGTERM from a scheduler (time
# limit, preemption, pod deletion; as a container's PID 1 this script would otherwise ignore it)
# or SIGINT make silodyn stop its cases, mark them cancelled and still write the shard file.
# (Forwarded as SIGTERM: a background child of a non-interactive shell starts with SIGINT ignored.)
set +e
# Which file is this run's: silodyn writes to a temporary name and renames it over $out, so a
# file this run wrote is a new inode. (Not removed first: a rerun refused for a bad option must
# leave the shard an earlier run wrote.)
identity() { stat -c '%d:%i:%Y:%s' "$1" 2>/dev/null || echo none; }
before="$(identity "$out")"
child=""
interrupted=0
trap 'interrupted=1; [ -z "$child" ] || kill -TERM "$child" 2>/dev/null' TERM INT
"$bin" run "$study" --shard "$index/$count" -o "$out" --progress json "${threads[@]}" "${extra[@]}" &
child=$!
[ "$interrupted" -eq 0 ] || kill -TERM "$child" 2>/dev/null
wait "$child"
rc=$?
# A trapped signal makes `wait` return early while silodyn is still finishing: wait again (once
# silodyn has exited, `wait` gives its exit status).
while [ "$interrupted" -eq 1 ]; do
  interrupted=0
  wait "$child"
  rc=$?
done
trap - TERM INT
set -e

if { [ "$rc" -eq 0 ] || [ "$rc" -eq 1 ]; } && { [ ! -f "$out" ] || [ "$(identity "$out")" = "$before" ]; }; then
  echo "$prog: silodyn run exited $rc but $out was not written by it (its output says where the results went)" >&2
  exit 1
fi
case "$rc" in
  0) exit 0 ;;
  1)
    # Some case is not ok. The file says which: cancelled (interrupted, e.g. the task was
    # preempted or hit its time limit) or failed (the case's own result).
    summary="$("$bin" inspect --json "$out" 2>&1)" || true
    if ! grep -Eq '"status" *: *"' <<<"$summary"; then
      echo "$prog: cannot read the case statuses of $out: $summary" >&2
      exit 1
    fi
    cancelled=$(grep -Ec '"status" *: *"cancelled"' <<<"$summary" || true)
    failed=$(grep -Ec '"status" *: *"failed"' <<<"$summary" || true)
    refused=$(grep -Ec '"status" *: *"refused"' <<<"$summary" || true)
    if [ "$cancelled" -gt 0 ]; then
      echo "$prog: shard $index of $count interrupted: $cancelled case(s) cancelled; rerun this index" >&2
      exit 1
    fi
    echo "$prog: shard $index of $count written: $failed case(s) failed, $refused refused (recorded in $out with their message; the merge keeps them)" >&2
    exit 0
    ;;
  *) exit "$rc" ;;
esac
