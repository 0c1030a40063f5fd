#!/usr/bin/env bash
# dem_threads.sh -- how `silodyn bench dem` scales from 1 to 2 threads, against what this
# machine's two cores give two independent processes (the ceiling for any 2-thread code).
#
# Usage: tests/bench/dem_threads.sh [--repeat N] [--bed FILE.h5] [--far NS] [-- EXTRA bench dem ARGS]
# Each round runs, in turn: one 1-thread run alone; one 2-thread run; two 1-thread runs at the
# same time (their throughputs added). Rounds alternate so that a drift of the machine's speed
# hits all three alike; the ratios are taken round by round and their medians printed.
# Before the first round and after the last, one-thread runs pinned to core 0 and to core 1
# give core_speed_ratio_before_after (the slower's rate over the faster's: on this VM the cores
# differ by up to 30 % at times, and then the speed-up means little: a warning says so), and
# build/bin/core_lines (tests/bench/core_lines.cpp)
# measures a cache line's round trip between the two cores: on a VM it depends on where the host
# put the two vCPUs, and the two-thread figure follows it (engine/dem/README.md, "Session 9").
# --far NS: before each round, wait (polling core_lines every 10 s, at most 30 min) until the
# round trip is at least NS, so that rounds at the far vCPU placement can be collected on a VM
# whose placement moves; each round's round trip is printed (round_trip_ns_per_round).
# thread_handoff_ns_per_round: each two-thread run's `thread_handoff_ns` at its end (the placement as
# that run saw it; null from a build that does not print it).
# Environment: SILODYN (default build/bin/silodyn under the repository root), CORE_LINES
# (default build/bin/core_lines; skipped when missing).
# stdout: one JSON line; exit 0 ok, 1 a run failed, 2 bad usage.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
silodyn="${SILODYN:-$root/build/bin/silodyn}"
core_lines="${CORE_LINES:-$root/build/bin/core_lines}"
source "$root/tests/bench/placement.sh"  # round_trip, placement_option, placement_reading
repeat=5
bed=""
extra=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --repeat) [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || { echo "dem_threads: --repeat needs a positive integer" >&2; exit 2; }
              repeat="$2"; shift 2 ;;
    --bed)    [[ $# -ge 2 ]] || { echo "dem_threads: --bed needs a file" >&2; exit 2; }
              bed="$2"; shift 2 ;;
    --far)    placement_option dem_threads "$1" "${2:-}"; shift 2 ;;
    --)       shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,22p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *)        echo "dem_threads: unknown argument '$1' (try --help)" >&2; exit 2 ;;
  esac
done
[[ -x "$silodyn" ]] || { echo "dem_threads: no silodyn at $silodyn (build it or set SILODYN)" >&2; exit 2; }
placement_check dem_threads
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
[[ -n "$bed" ]] || bed="$tmp/bed.h5"
args=(bench dem --bed "$bed" ${extra[@]+"${extra[@]}"})

rate() {  # rate FILE: particle_steps_per_s of the JSON line in FILE
  grep -o '"particle_steps_per_s":[0-9.eE+-]*' "$1" | cut -d: -f2
}
run() {  # run THREADS OUT
  "$silodyn" "${args[@]}" --threads "$1" > "$2" || { echo "dem_threads: run failed: $silodyn ${args[*]} --threads $1" >&2; exit 1; }
}

echo "dem_threads: settling or loading the bed ($bed) ..." >&2
run 1 "$tmp/warm.json"
core_ratio() {  # the slower core's one-thread rate over the faster's (runs pinned with taskset)
  if command -v taskset > /dev/null && [[ "$(nproc)" -ge 2 ]]; then
    taskset -c 0 "$silodyn" "${args[@]}" --threads 1 > "$tmp/c0.json" || { echo "dem_threads: pinned run failed" >&2; exit 1; }
    taskset -c 1 "$silodyn" "${args[@]}" --threads 1 > "$tmp/c1.json" || { echo "dem_threads: pinned run failed" >&2; exit 1; }
    /usr/bin/python3 -c "a, b = $(rate "$tmp/c0.json"), $(rate "$tmp/c1.json"); print(min(a, b) / max(a, b))"
  else
    echo null
  fi
}
rt_before="$(round_trip)"
cr_before="$(core_ratio)"
one=(); two=(); pair=(); rts=(); hos=()
for r in $(seq "$repeat"); do
  if [[ -n "$place_op" ]]; then
    rt="$(placement_reading)"
    rts+=("$rt")
  fi
  echo "dem_threads: round $r/$repeat" >&2
  run 1 "$tmp/one.json"
  run 2 "$tmp/two.json"
  run 1 "$tmp/pa.json" & pa=$!
  run 1 "$tmp/pb.json" & pb=$!
  wait $pa; wait $pb
  one+=("$(rate "$tmp/one.json")")
  two+=("$(rate "$tmp/two.json")")
  # the two-thread run's own hand-over figure (null from a build without it)
  ho="$(grep -o '"thread_handoff_ns":-\{0,1\}[0-9]*' "$tmp/two.json" | cut -d: -f2 || true)"
  hos+=("${ho:-null}")
  pair+=("$(/usr/bin/python3 -c "print($(rate "$tmp/pa.json") + $(rate "$tmp/pb.json"))")")
done
rt_after="$(round_trip)"
cr_after="$(core_ratio)"
/usr/bin/python3 - "${one[*]}" "${two[*]}" "${pair[*]}" "$rt_before" "$rt_after" "$cr_before" "$cr_after" "${hos[*]}" "${rts[*]+${rts[*]}}" <<'PY'
import json, statistics as st, sys
one, two, pair = ([float(x) for x in a.split()] for a in sys.argv[1:4])
rt = [None if x == "null" else float(x) for x in sys.argv[4:6]]
cr = [None if x == "null" else float(x) for x in sys.argv[6:8]]
handoff = [None if x == "null" else int(x) for x in sys.argv[8].split()]
per_round = [float(x) for x in sys.argv[9].split()] if len(sys.argv) > 9 and sys.argv[9] else None
if any(x is not None and x < 0.9 for x in cr):
    print("dem_threads: the two cores' one-thread speeds differ (slower / faster %s): the "
          "speed-up then depends on the core the one-thread runs land on; compare "
          "two_threads_of_ceiling_median instead" % cr, file=sys.stderr)
s2 = [b / a for a, b in zip(one, two)]
ceil = [c / a for a, c in zip(one, pair)]
frac = [b / c for b, c in zip(two, pair)]
print(json.dumps({
    "bench": "dem_threads",
    "one_thread_particle_steps_per_s": one,
    "two_threads_particle_steps_per_s": two,
    "two_processes_particle_steps_per_s": pair,
    "speedup_2_threads": s2,
    "speedup_2_threads_median": st.median(s2),
    "two_process_ceiling": ceil,
    "two_process_ceiling_median": st.median(ceil),
    "two_threads_of_ceiling_median": st.median(frac),
    "core_round_trip_ns_before_after": rt,
    "core_speed_ratio_before_after": cr,
    "thread_handoff_ns_per_round": handoff,
    **({"round_trip_ns_per_round": per_round} if per_round else {}),
}))
PY
