# placement.sh -- sourced by dem_threads.sh and dem_ab.sh: where the host has put the VM's two
# vCPUs, read with build/bin/core_lines (tests/bench/core_lines.cpp). Needs $core_lines set.
#   round_trip             the cores' round trip in ns, or null without core_lines
#   wait_round_trip OP NS  polls every 10 s (at most 30 min) until the round trip is >= NS (OP ge)
#                          or < NS (OP lt); prints it; exit 1 if it never comes
round_trip() {
  if [[ -x "$core_lines" ]]; then
    "$core_lines" | grep -o '"round_trip_ns": *[0-9.]*' | sed 's/.*: *//' || echo null
  else
    echo null
  fi
}
wait_round_trip() {
  local op="$1" ns="$2" waited=0 rt
  while :; do
    rt="$(round_trip)"
    if [[ "$op" == ge ]]; then (( ${rt%.*} >= ns )) && break; else (( ${rt%.*} < ns )) && break; fi
    [[ $waited -lt 1800 ]] || { echo "placement: the round trip did not get $op $ns ns in 30 min (last $rt ns)" >&2; exit 1; }
    sleep 10; waited=$((waited + 10))
  done
  echo "$rt"
}
