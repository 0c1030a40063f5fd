# placement.sh -- sourced by dem_threads.sh, dem_ab.sh and peer_threads.sh: where the host has put
# the VM's two vCPUs, read with build/bin/core_lines (tests/bench/core_lines.cpp). Needs
# $core_lines set.
#   round_trip             the cores' round trip in ns, or null without core_lines
#   wait_round_trip OP NS  polls every 10 s (at most 30 min) until the round trip is >= NS (OP ge)
#                          or < NS (OP lt); prints it; exit 1 if it never comes
#   placement_option WHO OPT NS   a script's --below NS (lt) or --above / --far NS (ge) into
#                          place_op and place_ns; exit 2, naming WHO and OPT, if NS is not a
#                          positive integer (the caller then shifts 2)
#   placement_check WHO    exit 2 if a placement was asked for and core_lines is missing
#   placement_reading      the round trip now: waited for (wait_round_trip) if a placement was
#                          asked for, else read once (round_trip)
place_op=""
place_ns=""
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
placement_option() {
  local who="$1" opt="$2" ns="${3:-}"
  [[ "$ns" =~ ^[1-9][0-9]*$ ]] || { echo "$who: $opt needs a round trip in ns (a positive integer)" >&2; exit 2; }
  place_op=ge; [[ "$opt" == --below ]] && place_op=lt
  place_ns="$ns"
}
placement_check() {
  [[ -z "$place_op" || -x "$core_lines" ]] || { echo "$1: the placement options need core_lines at $core_lines (build it or set CORE_LINES)" >&2; exit 2; }
}
placement_reading() {
  if [[ -n "$place_op" ]]; then wait_round_trip "$place_op" "$place_ns"; else round_trip; fi
}
