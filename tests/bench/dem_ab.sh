#!/usr/bin/env bash
# dem_ab.sh -- compare two silodyn builds on the same `bench dem` scene: the two binaries run in
# turn, N pairs, and the ratio B/A is taken pair by pair (median printed). On this kind of
# shared VM each core's speed jumps between levels (up to 1.4x) from one minute to the next, so
# with --cpu C every run is pinned to core C (taskset), which keeps a pair on one core's level;
# pinning only makes sense for --threads 1. Two threads depend on where the host has put the two
# vCPUs: --below NS / --above NS make each pair wait (polling build/bin/core_lines every 10 s, at
# most 30 min) for a round trip under / at least NS, and every pair's round trips before and
# after it are printed (round_trip_ns_per_pair; CORE_LINES overrides the binary).
#
# Usage: tests/bench/dem_ab.sh [--pairs N] [--cpu C] [--below NS | --above NS] A B [-- EXTRA bench dem ARGS]
#   e.g. tests/bench/dem_ab.sh --pairs 10 --cpu 1 old/silodyn build/bin/silodyn -- --threads 1 --time 0.3 --bed B.h5
# stdout: one JSON line (rates of A and B, ratios, median ratio, whether the state hashes agree);
# exit 0 ok, 1 a run failed, 2 bad usage.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
core_lines="${CORE_LINES:-$root/build/bin/core_lines}"
source "$root/tests/bench/placement.sh"  # round_trip, placement_option, placement_reading
pairs=8
cpu=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --pairs) [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || { echo "dem_ab: --pairs needs a positive integer" >&2; exit 2; }
             pairs="$2"; shift 2 ;;
    --cpu)   [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || { echo "dem_ab: --cpu needs a core number" >&2; exit 2; }
             cpu="$2"; shift 2 ;;
    --below|--above) placement_option dem_ab "$1" "${2:-}"; shift 2 ;;
    -h|--help) sed -n '2,15p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    --) break ;;
    -*) echo "dem_ab: unknown option '$1' (try --help)" >&2; exit 2 ;;
    *) break ;;
  esac
done
[[ $# -ge 2 ]] || { echo "dem_ab: need two binaries A and B (try --help)" >&2; exit 2; }
a="$1"; b="$2"; shift 2
[[ $# -eq 0 || "$1" == "--" ]] || { echo "dem_ab: unexpected '$1' (bench dem arguments go after --)" >&2; exit 2; }
[[ $# -gt 0 ]] && shift
for x in "$a" "$b"; do [[ -x "$x" ]] || { echo "dem_ab: '$x' is not an executable" >&2; exit 2; }; done
placement_check dem_ab
pin=()
if [[ -n "$cpu" ]]; then
  command -v taskset >/dev/null || { echo "dem_ab: --cpu needs taskset (util-linux)" >&2; exit 2; }
  pin=(taskset -c "$cpu")
fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

field() {  # field FILE NAME
  grep -o "\"$2\":\"\\{0,1\\}[0-9a-fA-F.eE+-]*" "$1" | cut -d: -f2 | tr -d '"'
}
ra=(); rb=(); ha=""; hb=""; rts=()
for k in $(seq "$pairs"); do
  rt0="$(placement_reading)"
  echo "dem_ab: pair $k/$pairs" >&2
  for side in a b; do
    bin="$a"; [[ "$side" == b ]] && bin="$b"
    ${pin[@]+"${pin[@]}"} "$bin" bench dem "$@" > "$tmp/$side.json" ||
      { echo "dem_ab: run failed: $bin bench dem $*" >&2; exit 1; }
  done
  ra+=("$(field "$tmp/a.json" particle_steps_per_s)")
  rb+=("$(field "$tmp/b.json" particle_steps_per_s)")
  ha="$(field "$tmp/a.json" state_hash)"; hb="$(field "$tmp/b.json" state_hash)"
  rts+=("$rt0,$(round_trip)")
done
/usr/bin/python3 - "${ra[*]}" "${rb[*]}" "$ha" "$hb" "${rts[*]}" <<'PY'
import json, statistics as st, sys
a, b = ([float(x) for x in s.split()] for s in sys.argv[1:3])
r = [y / x for x, y in zip(a, b)]
rt = [[None if v == "null" else float(v) for v in p.split(",")] for p in sys.argv[5].split()]
print(json.dumps({"bench": "dem_ab", "a_particle_steps_per_s": a, "b_particle_steps_per_s": b,
                  "ratio_b_over_a": r, "ratio_median": st.median(r),
                  "same_state_hash": sys.argv[3] == sys.argv[4],
                  "round_trip_ns_per_pair": rt}))
PY
