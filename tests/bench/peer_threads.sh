#!/usr/bin/env bash
# peer_threads.sh -- how silodyn and LIGGGHTS 3.8 each scale from one core to two on the same
# bed: rounds of tests/bench/dem_vs_liggghts.sh --procs 1 then --procs 2 (LIGGGHTS as one then
# two MPI ranks, silodyn with one then two threads; in each call the two codes run in turn),
# each code's speed-up taken round by round and the medians printed. Before each call
# build/bin/core_lines measures a cache line's round trip between the two cores (where the host
# put the VM's two vCPUs; engine/dem/README.md, "Session 9"): round_trip_ns_per_round holds
# [before the one-core call, before the two-core call] for each round.
#
# Usage: tests/bench/peer_threads.sh [--repeat N] [--below NS | --above NS] --bed FILE.h5
#                                     [-- EXTRA dem_vs_liggghts ARGS]
#   --repeat N:    rounds (default 5; about 40 s each on the paper bed)
#   --below NS / --above NS: before each call, wait (polling core_lines every 10 s, at most 30
#                  min: tests/bench/placement.sh) for a round trip under / at least NS, so that
#                  rounds at one vCPU placement can be collected on a VM whose placement moves
#   --bed FILE.h5: a silodyn bed (`silodyn bench dem --bed FILE.h5` saves one); both codes
#                  start every run from it (dem_vs_liggghts.sh --bed), so no run settles one
#   EXTRA: the scene's size and steps (--particles, --length, --steps, --seed,
#          --contact-precision); --procs, --cpu, --bed, --same-bed and --liggghts-only are
#          this script's own and refused there
#   e.g. tests/bench/peer_threads.sh --repeat 6 --bed B.h5
# Environment: as dem_vs_liggghts.sh (SILODYN, LIGGGHTS); CORE_LINES (default
# build/bin/core_lines; round trips null when missing).
# stdout: one JSON line; exit 0 ok, 1 a run failed, 2 bad usage.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
core_lines="${CORE_LINES:-$root/build/bin/core_lines}"
source "$root/tests/bench/placement.sh"  # round_trip, placement_option, placement_reading
repeat=5
bed=""
extra=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --repeat|--repeat=*)
              if [[ "$1" == *=* ]]; then v="${1#*=}"; shift; else v="${2:-}"; shift $(( $# >= 2 ? 2 : 1 )); fi
              [[ "$v" =~ ^[1-9][0-9]*$ ]] || { echo "peer_threads: --repeat needs a positive integer, got '$v'" >&2; exit 2; }
              repeat="$v" ;;
    --bed|--bed=*)
              if [[ "$1" == *=* ]]; then bed="${1#*=}"; shift; else bed="${2:-}"; shift $(( $# >= 2 ? 2 : 1 )); fi
              [[ -n "$bed" ]] || { echo "peer_threads: --bed needs a file" >&2; exit 2; } ;;
    --below|--above) placement_option peer_threads "$1" "${2:-}"; shift 2 ;;
    --)       shift; extra=("$@"); break ;;
    -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "${BASH_SOURCE[0]}"; exit 0 ;;
    *)        echo "peer_threads: unknown argument '$1' (try --help)" >&2; exit 2 ;;
  esac
done
[[ -n "$bed" ]] || { echo "peer_threads: --bed FILE.h5 is required (save one with: silodyn bench dem --bed FILE.h5)" >&2; exit 2; }
[[ -f "$bed" && -r "$bed" ]] || { echo "peer_threads: --bed: '$bed' is not a readable file" >&2; exit 2; }
for a in ${extra[@]+"${extra[@]}"}; do
  case "$a" in
    --procs|--procs=*|--cpu|--cpu=*|--bed|--bed=*|--same-bed|--liggghts-only)
      echo "peer_threads: '$a' after -- is this script's own choice (each round runs --procs 1 and 2 on --bed); drop it" >&2; exit 2 ;;
  esac
done
(( $(nproc) >= 2 )) || { echo "peer_threads: needs two cores, this machine has $(nproc)" >&2; exit 2; }
placement_check peer_threads
command -v mpirun >/dev/null || { echo "peer_threads: LIGGGHTS' two-core runs need mpirun (apt-get install liggghts brings openmpi-bin)" >&2; exit 2; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

rts=()
for r in $(seq "$repeat"); do
  for p in 1 2; do
    rts+=("$(placement_reading)")
    echo "peer_threads: round $r/$repeat, $p core(s) ..." >&2
    rc=0
    "$root/tests/bench/dem_vs_liggghts.sh" --procs "$p" --bed "$bed" ${extra[@]+"${extra[@]}"} \
      > "$tmp/r${r}_p$p.json" || rc=$?
    # (its exit 2, bad usage or a missing binary, stays 2)
    [[ $rc -eq 0 ]] || { echo "peer_threads: dem_vs_liggghts.sh --procs $p failed (exit $rc)" >&2; exit $(( rc == 2 ? 2 : 1 )); }
  done
done
/usr/bin/python3 - "$tmp" "$repeat" "${rts[@]}" <<'PY'
import json, statistics as st, sys
tmp, repeat, rts = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
runs = [[json.load(open(f"{tmp}/r{r}_p{p}.json")) for p in (1, 2)] for r in range(1, repeat + 1)]
def rates(code, p):
    return [round_[p - 1][f"{code}_particle_steps_per_s"] for round_ in runs]
out = {"bench": "peer_threads", "particles": runs[0][0]["particles"], "steps": runs[0][0]["steps"]}
for code in ("liggghts", "silodyn"):
    one, two = rates(code, 1), rates(code, 2)
    s = [b / a for a, b in zip(one, two)]
    out.update({f"{code}_one_core_particle_steps_per_s": one, f"{code}_two_cores_particle_steps_per_s": two,
                f"{code}_speedup_2": s, f"{code}_speedup_2_median": st.median(s)})
out["silodyn_over_liggghts_two_cores_median"] = st.median(
    [s / l for s, l in zip(rates("silodyn", 2), rates("liggghts", 2))])
def num(x):  # core_lines' reading; null when missing or unreadable
    try:
        return float(x)
    except ValueError:
        return None
rt = [num(x) for x in rts]
out["round_trip_ns_per_round"] = [rt[2 * k:2 * k + 2] for k in range(repeat)]
print(json.dumps(out))
PY
