#!/usr/bin/env bash
# Join the N shard files that deploy/cluster/run-shard.sh wrote into one results file: the file
# a single `silodyn run STUDY.json` gives (equal in every dataset and attribute except the
# timing fields).
#
#   merge-shards.sh OUTDIR COUNT OUT.h5 [STUDY]
#
# Expects OUTDIR/<study>.shard-I-of-COUNT.h5 for every I in 1..COUNT. <study> is the study
# file's name without .json; without the STUDY argument it is taken from the shard files in
# OUTDIR (there must be one study with COUNT shards there). Any shard missing: exit 2, listing
# every missing file, and nothing is written. Then runs `silodyn merge` (which checks that the
# files are the shards of one study, each once) and prints the summary table.
#
# Environment: SILODYN_BIN (default: `silodyn` on PATH).
# Exit code, as a single `silodyn run` of the study: 0 every case ok, 1 some case failed or was
# cancelled (the merged file is written and says which), 2 missing shards or invalid input.
set -euo pipefail

prog="merge-shards.sh"
die() { echo "$prog: $*" >&2; exit 2; }
usage="usage: $prog OUTDIR COUNT OUT.h5 [STUDY]"

if [ $# -lt 3 ] || [ $# -gt 4 ]; then die "$usage"; fi
outdir="$1"
count="$2"
merged="$3"
study="${4:-}"

[[ "$count" =~ ^[0-9]+$ ]] || die "COUNT is \"$count\", not a whole number"
count=$((10#$count))
[ "$count" -ge 1 ] || die "COUNT is $count (allowed: 1 or more)"
[ -d "$outdir" ] || die "shard directory $outdir does not exist"
bin="${SILODYN_BIN:-silodyn}"
command -v "$bin" >/dev/null 2>&1 || die "silodyn executable \"$bin\" not found (set SILODYN_BIN or put silodyn on PATH)"

if [ -z "$study" ]; then
  # The studies that have shard files of this count in OUTDIR.
  shopt -s nullglob
  stems=()
  for f in "$outdir"/*.shard-*-of-"$count".h5; do
    b="$(basename "$f")"
    [[ "$b" =~ ^(.+)\.shard-[0-9]+-of-${count}\.h5$ ]] || continue
    s="${BASH_REMATCH[1]}"
    [[ " ${stems[*]-} " == *" $s "* ]] || stems+=("$s")
  done
  shopt -u nullglob
  if [ ${#stems[@]} -eq 0 ]; then
    missing=()
    for ((i = 1; i <= count; i++)); do missing+=("$outdir/<study>.shard-$i-of-$count.h5"); done
    die "no shard files of $count shards in $outdir; missing: ${missing[*]}"
  fi
  if [ ${#stems[@]} -gt 1 ]; then
    die "$outdir holds the shards of several studies (${stems[*]}); name one: $usage"
  fi
  study="${stems[0]}"
fi
study="${study%.json}"
study="$(basename "$study")"

parts=()
missing=()
for ((i = 1; i <= count; i++)); do
  f="$outdir/$study.shard-$i-of-$count.h5"
  if [ -f "$f" ]; then
    parts+=("$f")
  else
    missing+=("$f")
  fi
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "$prog: ${#missing[@]} of $count shard files missing (nothing merged):" >&2
  printf '  %s\n' "${missing[@]}" >&2
  exit 2
fi

"$bin" merge "${parts[@]}" -o "$merged" || exit 2
# The summary table, and the exit code a single run gives: 0 every case ok, 1 otherwise.
set +e
"$bin" inspect "$merged"
rc=$?
set -e
[ "$rc" -le 1 ] || exit 2
exit "$rc"
