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
# --speedup T: compare the two builds' speed-ups instead of their rates: in each pair A and B
# each run with --threads 1 and --threads T (A 1, A T, B 1, B T), each build's speed-up is taken
# within the pair, and the ratio of B's to A's printed (speedup_ratio_median, and in how many
# pairs B's is the higher). A build's code layout alone can move its one-thread rate by 2 %
# (engine/dem/README.md, "Session 23"), so a rate ratio between builds says little about how
# each scales; the speed-up, both of its runs from one binary, does. EXTRA must not hold --threads.
#
# Usage: tests/bench/dem_ab.sh [--pairs N] [--cpu C] [--below NS | --above NS] [--speedup T] A B [-- EXTRA bench dem ARGS]
#   e.g. tests/bench/dem_ab.sh --pairs 10 --cpu 1 old/silodyn build/bin/silodyn -- --threads 1 --time 0.3 --bed B.h5
#        tests/bench/dem_ab.sh --pairs 20 --speedup 2 old/silodyn build/bin/silodyn -- --time 0.5 --bed B.h5
# stdout: one JSON line (rates of A and B, ratios, median ratio, whether the state hashes agree;
# with --speedup, the rates at 1 and T threads, each build's speed-ups and their ratios);
# exit 0 ok, 1 a run failed, 2 bad usage.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
core_lines="${CORE_LINES:-$root/build/bin/core_lines}"
source "$root/tests/bench/placement.sh"  # round_trip, placement_option, placement_reading
pairs=8
cpu=""
speedup=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --pairs) [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || { echo "dem_ab: --pairs needs a positive integer" >&2; exit 2; }
             pairs="$2"; shift 2 ;;
    --cpu)   [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || { echo "dem_ab: --cpu needs a core number" >&2; exit 2; }
             cpu="$2"; shift 2 ;;
    --below|--above) placement_option dem_ab "$1" "${2:-}"; shift 2 ;;
    --speedup) [[ $# -ge 2 && "$2" =~ ^[2-9]$|^[1-9][0-9]+$ ]] || { echo "dem_ab: --speedup needs a thread count of 2 or more" >&2; exit 2; }
             speedup="$2"; shift 2 ;;
    -h|--help) sed -n '2,23p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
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
if [[ -n "$speedup" ]]; then
  for x in "$@"; do
    [[ "$x" != --threads* ]] || { echo "dem_ab: with --speedup the thread counts are the script's (1 and $speedup): drop --threads from the bench dem arguments" >&2; exit 2; }
  done
fi
placement_check dem_ab
pin=()
[[ -z "$cpu" || -z "$speedup" ]] || { echo "dem_ab: --cpu pins every run to one core, which --speedup's runs of $speedup threads cannot use" >&2; exit 2; }
if [[ -n "$cpu" ]]; then
  command -v taskset >/dev/null || { echo "dem_ab: --cpu needs taskset (util-linux)" >&2; exit 2; }
  pin=(taskset -c "$cpu")
fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

field() {  # field FILE NAME
  grep -o "\"$2\":\"\\{0,1\\}[0-9a-fA-F.eE+-]*" "$1" | cut -d: -f2 | tr -d '"'
}
# runs: the thread counts of each side's runs in a pair (none: the arguments' own)
runs=(""); [[ -n "$speedup" ]] && runs=(1 "$speedup")
ra=(); rb=(); ra2=(); rb2=(); hashes=(); rts=()
for k in $(seq "$pairs"); do
  rt0="$(placement_reading)"
  echo "dem_ab: pair $k/$pairs" >&2
  for side in a b; do
    bin="$a"; [[ "$side" == b ]] && bin="$b"
    for t in "${runs[@]}"; do
      th=(); [[ -n "$t" ]] && th=(--threads "$t")
      ${pin[@]+"${pin[@]}"} "$bin" bench dem "$@" ${th[@]+"${th[@]}"} > "$tmp/$side$t.json" ||
        { echo "dem_ab: run failed: $bin bench dem $* ${th[*]}" >&2; exit 1; }
      hashes+=("$(field "$tmp/$side$t.json" state_hash)")
    done
  done
  ra+=("$(field "$tmp/a${runs[0]}.json" particle_steps_per_s)")
  rb+=("$(field "$tmp/b${runs[0]}.json" particle_steps_per_s)")
  if [[ -n "$speedup" ]]; then
    ra2+=("$(field "$tmp/a$speedup.json" particle_steps_per_s)")
    rb2+=("$(field "$tmp/b$speedup.json" particle_steps_per_s)")
  fi
  rts+=("$rt0,$(round_trip)")
done
same=true
for h in "${hashes[@]}"; do [[ "$h" == "${hashes[0]}" ]] || same=false; done
/usr/bin/python3 - "${ra[*]}" "${rb[*]}" "$same" "${rts[*]}" "$speedup" "${ra2[*]-}" "${rb2[*]-}" <<'PY'
import json, statistics as st, sys
a, b = ([float(x) for x in s.split()] for s in sys.argv[1:3])
rt = [[None if v == "null" else float(v) for v in p.split(",")] for p in sys.argv[4].split()]
out = {"bench": "dem_ab"}
if not sys.argv[5]:
    r = [y / x for x, y in zip(a, b)]
    out.update({"a_particle_steps_per_s": a, "b_particle_steps_per_s": b,
                "ratio_b_over_a": r, "ratio_median": st.median(r)})
else:
    t = int(sys.argv[5])
    a2, b2 = ([float(x) for x in s.split()] for s in sys.argv[6:8])
    sa = [y / x for x, y in zip(a, a2)]
    sb = [y / x for x, y in zip(b, b2)]
    q = [y / x for x, y in zip(sa, sb)]
    out.update({"threads": t, "a_one_thread_particle_steps_per_s": a, f"a_{t}_threads_particle_steps_per_s": a2,
                "b_one_thread_particle_steps_per_s": b, f"b_{t}_threads_particle_steps_per_s": b2,
                "one_thread_ratio_b_over_a_median": st.median(y / x for x, y in zip(a, b)),
                f"{t}_threads_ratio_b_over_a_median": st.median(y / x for x, y in zip(a2, b2)),
                "a_speedup": sa, "b_speedup": sb,
                "a_speedup_median": st.median(sa), "b_speedup_median": st.median(sb),
                "speedup_ratio_b_over_a": q, "speedup_ratio_median": st.median(q),
                "pairs_b_speedup_higher": sum(x > 1 for x in q)})
out.update({"same_state_hash": sys.argv[3] == "true", "round_trip_ns_per_pair": rt})
print(json.dumps(out))
PY
