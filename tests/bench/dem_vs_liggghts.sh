#!/usr/bin/env bash
# dem_vs_liggghts.sh -- run the paper-bed DEM scene in LIGGGHTS 3.8 and in `silodyn bench dem`,
# both on one core (or both on N: --procs), and print one JSON line comparing throughput
# (particle-steps/s) and the cargo centre-of-mass x shift over the timed phase. See
# tests/bench/README.md.
#
# Usage: tests/bench/dem_vs_liggghts.sh [--repeat N] [--liggghts-only] [--particles N]
#                                       [--length L] [--steps N] [--seed PRIME] [--same-bed]
#                                       [--bed FILE] [--cpu C] [--procs N]
#                                       [--contact-precision P] [--keep-tmp]
#   --length L: a box L m long with the paper's 2 x 1.5 m section (default 3, the paper's);
#               50,000 spheres in 30 m or 1,000,000 in 600 m fill it as 5000 fill 3
#   --same-bed: LIGGGHTS runs the timed phase from silodyn's settled bed (silodyn --bed,
#               converted to a LIGGGHTS data file; needs python3-h5py) instead of its own
#   --bed FILE: --same-bed from this silodyn bed (saved before by `silodyn bench dem --bed`
#               with the same --particles and --length), so that no run settles one
#   --cpu C:    pin every run of both codes to core C (taskset). On a VM whose cores run at
#               different speeds from minute to minute, an unpinned run's rate depends on the
#               core it lands on; pinned, run i of each code (taken in turn) sees one core's
#               level, and ratio_pairs (silodyn run i / LIGGGHTS run i) compares like with like
#   --procs N:  both codes on N cores: LIGGGHTS as N MPI ranks (mpirun -np N, its own
#               domain decomposition), silodyn with --threads N (default 1; not with --cpu).
#               Each code's scaling is two calls, --procs 1 and --procs N, on the same --bed
#   --contact-precision P: silodyn's pair contacts in `auto`, `double` or `float32` (`bench dem
#               --contact-precision`; not given: bench dem's default, auto, which is float32 for
#               this linear law; LIGGGHTS is double either way)
# Environment:
#   SILODYN   silodyn binary (default: build/bin/silodyn under the repository root)
#   LIGGGHTS  LIGGGHTS binary (default: liggghts, else the first lmp_* on PATH)
#
# stdout: exactly one JSON line. Progress and warnings go to stderr.
# Exit codes: 0 ok, 1 a run failed or its output could not be parsed, 2 bad usage or a
# missing binary.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
input="$here/liggghts/paper_bed.in"
PY=/usr/bin/python3   # Debian's python3 (standard library only)

repeat=1
liggghts_only=0
particles=5000
steps=20000
seed=32452843
particles_set=0
length=3
length_set=0
bed_given=""
steps_set=0
keep_tmp=0
same_bed=0
cpu=""
procs=1
contact_precision=""

die() { echo "dem_vs_liggghts: $*" >&2; exit 2; }
log() { echo "dem_vs_liggghts: $*" >&2; }
usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "${BASH_SOURCE[0]}"; }  # the header comment
is_posint() { [[ "$1" =~ ^[1-9][0-9]*$ ]]; }

while [[ $# -gt 0 ]]; do
  case "$1" in
    --repeat)        [[ $# -ge 2 ]] || die "--repeat needs a value"; repeat="$2"; shift 2 ;;
    --repeat=*)      repeat="${1#*=}"; shift ;;
    --liggghts-only) liggghts_only=1; shift ;;
    --particles)     [[ $# -ge 2 ]] || die "--particles needs a value"; particles="$2"; particles_set=1; shift 2 ;;
    --particles=*)   particles="${1#*=}"; particles_set=1; shift ;;
    --steps)         [[ $# -ge 2 ]] || die "--steps needs a value"; steps="$2"; steps_set=1; shift 2 ;;
    --steps=*)       steps="${1#*=}"; steps_set=1; shift ;;
    --seed)          [[ $# -ge 2 ]] || die "--seed needs a value"; seed="$2"; shift 2 ;;
    --seed=*)        seed="${1#*=}"; shift ;;
    --keep-tmp)      keep_tmp=1; shift ;;
    --same-bed)      same_bed=1; shift ;;
    --length)        [[ $# -ge 2 ]] || die "--length needs a value"; length="$2"; length_set=1; shift 2 ;;
    --length=*)      length="${1#*=}"; length_set=1; shift ;;
    --bed)           [[ $# -ge 2 ]] || die "--bed needs a file"; bed_given="$2"; same_bed=1; shift 2 ;;
    --bed=*)         bed_given="${1#*=}"; same_bed=1; shift ;;
    --cpu)           [[ $# -ge 2 ]] || die "--cpu needs a core number"; cpu="$2"; shift 2 ;;
    --cpu=*)         cpu="${1#*=}"; shift ;;
    --procs)         [[ $# -ge 2 ]] || die "--procs needs a core count"; procs="$2"; shift 2 ;;
    --procs=*)       procs="${1#*=}"; shift ;;
    --contact-precision)   [[ $# -ge 2 ]] || die "--contact-precision needs auto, double or float32"; contact_precision="$2"; shift 2 ;;
    --contact-precision=*) contact_precision="${1#*=}"; shift ;;
    -h|--help)       usage; exit 0 ;;
    *)               die "unknown argument '$1' (try --help)" ;;
  esac
done

is_posint "$repeat"    || die "--repeat must be a positive integer, got '$repeat'"
is_posint "$particles" || die "--particles must be a positive integer, got '$particles'"
[[ "$length" =~ ^[0-9]+([.][0-9]+)?$ ]] && "$PY" -c 'import sys; sys.exit(0 if float(sys.argv[1]) >= 0.2 else 1)' "$length" \
  || die "--length must be a box length in metres, at least 0.2 (a number like 30 or 3.5), got '$length'"
if [[ -n "$bed_given" ]]; then
  [[ -f "$bed_given" && -r "$bed_given" ]] || die "--bed: '$bed_given' is not a readable file"
fi
case "$contact_precision" in
  ""|auto|double|float32) ;;
  *) die "--contact-precision must be auto, double or float32, got '$contact_precision'" ;;
esac
is_posint "$procs" || die "--procs must be a positive integer (cores), got '$procs'"
(( procs <= $(nproc) )) || die "--procs $procs: this machine has $(nproc) cores"
[[ "$procs" -eq 1 || -z "$cpu" ]] || die "--cpu pins to one core: it cannot go with --procs $procs"
mpi=()
if [[ "$procs" -gt 1 ]]; then
  command -v mpirun >/dev/null || die "--procs $procs runs LIGGGHTS under mpirun (Debian package openmpi-bin, installed with liggghts)"
  # OpenMPI refuses root without both variables; each rank bound to its own core
  mpi=(env OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 mpirun -np "$procs" --bind-to core)
fi
pin=()
if [[ -n "$cpu" ]]; then
  [[ "$cpu" =~ ^[0-9]+$ ]] || die "--cpu must be a core number (0 to $(( $(nproc) - 1 )) here), got '$cpu'"
  (( cpu < $(nproc) )) || die "--cpu $cpu: this machine has cores 0 to $(( $(nproc) - 1 ))"
  command -v taskset >/dev/null || die "--cpu needs taskset (Debian package util-linux)"
  pin=(taskset -c "$cpu")
fi
is_posint "$steps"     || die "--steps must be a positive integer, got '$steps'"
is_posint "$seed"      || die "--seed must be a positive integer, got '$seed'"

[[ -x "$PY" ]] || die "$PY not found (Debian's python3 parses the logs: apt-get install python3)"
[[ -f "$input" ]] || die "LIGGGHTS input $input not found"
if [[ "$same_bed" -eq 1 ]]; then
  [[ "$liggghts_only" -eq 0 ]] || die "--same-bed needs silodyn (it supplies the bed): drop --liggghts-only"
  "$PY" -c 'import h5py, numpy' 2>/dev/null \
    || die "--same-bed reads silodyn's HDF5 bed with h5py: apt-get install python3-h5py"
fi

# LIGGGHTS's random generator accepts only primes > 10000 as seeds, and the insertion seed
# must differ from the particle-template seeds in paper_bed.in (67867967, 67867979).
"$PY" -c 'import sys; n = int(sys.argv[1]); sys.exit(0 if 10000 < n < 2**31 and all(n % d for d in range(2, int(n ** 0.5) + 1)) else 1)' "$seed" \
  || die "--seed must be a prime between 10000 and 2^31 (LIGGGHTS requires it), got '$seed'; e.g. 15485863, 32452843, 49979687"
case "$seed" in
  67867967|67867979) die "--seed $seed is taken by the particle templates in paper_bed.in; pick another prime" ;;
esac

# --- binaries, checked before anything runs ----------------------------------------------
lig="${LIGGGHTS:-}"
if [[ -z "$lig" ]]; then
  if command -v liggghts >/dev/null 2>&1; then
    lig=liggghts
  else
    lig="$(compgen -c lmp_ 2>/dev/null | head -n 1 || true)"
  fi
fi
if [[ -z "$lig" ]] || ! command -v "$lig" >/dev/null 2>&1; then
  die "LIGGGHTS not found (set LIGGGHTS=path, or apt-get install liggghts)"
fi
lig="$(command -v "$lig")"
command -v stdbuf >/dev/null 2>&1 || die "stdbuf (coreutils) not found"

silodyn=""
if [[ "$liggghts_only" -eq 0 ]]; then
  silodyn="${SILODYN:-$root/build/bin/silodyn}"
  if [[ ! -x "$silodyn" ]]; then
    die "silodyn binary not found or not executable at '$silodyn': build it first (deploy/dev.sh test, or cmake --build build), set SILODYN=/path/to/silodyn, or pass --liggghts-only"
  fi
  # Check before spending a minute on LIGGGHTS that this silodyn has `bench dem` (CLI11
  # prints "Usage: ... bench dem [OPTIONS]" for a subcommand it knows, and the top-level
  # help for one it does not) and the options that are going to be passed.
  sil_help="$("$silodyn" bench dem --help 2>&1 </dev/null || true)"
  if ! grep -qE 'bench[[:space:]]+dem' <<<"$sil_help"; then
    die "'$silodyn' has no 'bench dem' subcommand yet (its 'bench dem --help' shows no such usage): build a silodyn that has it, set SILODYN=/path/to/silodyn, or pass --liggghts-only"
  fi
  opts=(--threads)
  if [[ "$particles_set" -eq 1 ]]; then opts+=(--particles); fi
  if [[ "$length_set" -eq 1 ]]; then opts+=(--length); fi
  for opt in "${opts[@]}"; do
    grep -q -- "$opt" <<<"$sil_help" \
      || die "'$silodyn bench dem' has no $opt option (see '$silodyn bench dem --help'); pass --liggghts-only or drop the option"
  done
  if [[ -n "$contact_precision" ]] && ! grep -q -- '--contact-precision' <<<"$sil_help"; then
    die "'$silodyn bench dem' has no --contact-precision option"
  fi
  if [[ "$same_bed" -eq 1 ]] && ! grep -q -- '--bed' <<<"$sil_help"; then
    die "'$silodyn bench dem' has no --bed option, which --same-bed needs"
  fi
  # The step count: `--steps N` where silodyn has it, else `--time N*dt` (dt = 1e-4 s in
  # both codes; silodyn rounds time/dt to the nearest step).
  sil_steps_args=()
  if [[ "$steps_set" -eq 1 ]]; then
    if grep -qE -- '--steps\b' <<<"$sil_help"; then
      sil_steps_args=(--steps "$steps")
    elif grep -qE -- '--time\b' <<<"$sil_help"; then
      sil_steps_args=(--time "$("$PY" -c 'import sys; print(repr(int(sys.argv[1]) * 1e-4))' "$steps")")
    else
      die "'$silodyn bench dem' has neither --steps nor --time (see '$silodyn bench dem --help'); pass --liggghts-only or drop --steps"
    fi
  fi
fi

tmp="$(mktemp -d "${TMPDIR:-/tmp}/dem_vs_liggghts.XXXXXX")"
if [[ "$keep_tmp" -eq 1 ]]; then
  log "keeping run directories in $tmp"
else
  trap 'rm -rf "$tmp"' EXIT
fi
# A failed run keeps everything for inspection.
keep_for_failure() { trap - EXIT; log "run directories kept in $tmp"; }

loadavg_start="$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || true)"

# --- one LIGGGHTS run: appends one JSON object (its figures) to $2 ------------------------
run_liggghts() {
  local i="$1" samples="$2" dir="$tmp/liggghts_$1"
  mkdir -p "$dir"
  if [[ "$same_bed" -eq 1 ]]; then
    log "LIGGGHTS run $i/$repeat: silodyn's bed, $steps timed steps ..."
  else
    log "LIGGGHTS run $i/$repeat: $particles particles, $steps timed steps (settling first) ..."
  fi
  # stdbuf -oL: on an error LIGGGHTS calls MPI_Abort, which would drop buffered output.
  # `time` records wall, user and sys seconds of the whole process: (user+sys)/wall well
  # below 1 means it shared its core with other work and the sample is suspect.
  local TIMEFORMAT="%R %U %S"
  local bed_vars=()
  if [[ "$same_bed" -eq 1 ]]; then bed_vars=(-var from_bed 1 -var bed_data "$bed_data"); fi
  if ! { time (cd "$dir" && OMP_NUM_THREADS=1 "${pin[@]}" "${mpi[@]}" stdbuf -oL -eL "$lig" -in "$input" \
          -var np "$particles" -var nsteps "$steps" -var seed "$seed" -var length "$length" "${bed_vars[@]}" \
          >"$dir/out.txt" 2>&1 </dev/null); } 2>"$dir/time.txt"; then
    log "LIGGGHTS run $i failed; last lines of $dir/out.txt:"
    grep -v '^insertion: ' "$dir/out.txt" | tail -n 20 >&2 || true
    keep_for_failure
    return 1
  fi
  "$PY" - "$dir/out.txt" "$dir/time.txt" "$procs" >>"$samples" <<'PYEOF' || { keep_for_failure; return 1; }
import json, re, sys
path, time_path, want_procs = sys.argv[1], sys.argv[2], int(sys.argv[3])
text = open(path, errors="replace").read()
try:
    real, user, sys_s = (float(v) for v in open(time_path).read().split()[-3:])
    cpu_share = (user + sys_s) / real if real > 0 else None
except (OSError, ValueError):
    real, cpu_share = None, None

def fail(msg):
    sys.exit(f"dem_vs_liggghts: {msg} ({path})")

def tagged(tag):
    m = re.search(rf"^{tag} (.*)$", text, re.M)
    if not m:
        fail(f"no {tag} line in the LIGGGHTS output")
    tok = m.group(1).split()
    return dict(zip(tok[0::2], tok[1::2]))

begin = text.find("SILODYN_TIMED_PHASE_BEGIN")
if begin < 0:
    fail("no SILODYN_TIMED_PHASE_BEGIN marker in the LIGGGHTS output")
timed = text[begin:]
m = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", timed)
if not m:
    fail("no 'Loop time' line after the timed-phase marker")
loop, procs, nsteps, natoms = float(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4))
if procs != want_procs:
    fail(f"LIGGGHTS ran on {procs} procs, expected {want_procs}")
builds = re.search(r"Neighbor list builds = (\d+)", timed)
dangerous = re.search(r"Dangerous builds = (\d+)", timed)
ticks = dict((m.group(1), (int(m.group(2)) + int(m.group(3))) / int(m.group(4)))
             for m in re.finditer(r"^SILODYN_CPU_TICKS (begin|end) (\d+) (\d+) (\d+)\s*$", text, re.M))
# (rank 0's process only: with more ranks the CPU figure would miss the others)
timed_cpu_s = ticks["end"] - ticks["begin"] if len(ticks) == 2 and want_procs == 1 else None
ins = tagged("SILODYN_INSERTED")
if int(ins["particles"]) != int(ins["requested"]):
    fail(f"LIGGGHTS inserted only {ins['particles']} of {ins['requested']} particles "
         "(fix insert/pack found no room: ask for fewer)")
res, settle = tagged("SILODYN_RESULT"), tagged("SILODYN_SETTLE")
print(json.dumps(dict(
    loop_time_s=loop, particles=natoms, steps=nsteps,
    particle_steps_per_s=natoms * nsteps / loop,
    cog_x0_m=float(res["cog_x0_m"]), cog_x_shift_m=float(res["cog_x_shift_m"]),
    settled=settle["settled"] in ("yes", "loaded"), bed_loaded=settle["settled"] == "loaded",
    settle_steps=int(settle["settle_steps"]),
    settle_ke_trans_J=float(settle["ke_trans_J"]), settle_ke_rot_J=float(settle["ke_rot_J"]),
    process_wall_s=real, process_cpu_share=cpu_share, timed_cpu_s=timed_cpu_s,
    cpu_particle_steps_per_s=natoms * nsteps / timed_cpu_s if timed_cpu_s else None,
    neighbor_builds=int(builds.group(1)) if builds else None,
    dangerous_builds=int(dangerous.group(1)) if dangerous else None)))
PYEOF
}

# --- one silodyn run: appends its JSON line to $2, its CPU share to $3 --------------------
run_silodyn() {
  local i="$1" samples="$2" shares="$3" dir="$tmp/silodyn_$1"
  mkdir -p "$dir"
  local args=(bench dem --threads "$procs")
  # Pass the sizes only when asked for: the defaults of `silodyn bench dem` are the scene's.
  if [[ "$particles_set" -eq 1 ]]; then args+=(--particles "$particles"); fi
  if [[ "$length_set" -eq 1 ]]; then args+=(--length "$length"); fi
  args+=("${sil_steps_args[@]}")
  if [[ -n "$contact_precision" ]]; then args+=(--contact-precision "$contact_precision"); fi
  # --same-bed: the first run settles and saves the bed, the later ones load it.
  if [[ "$same_bed" -eq 1 ]]; then args+=(--bed "$bed_h5"); fi
  log "silodyn run $i/$repeat: $silodyn ${args[*]} ..."
  local TIMEFORMAT="%R %U %S"
  if ! { time (cd "$dir" && OMP_NUM_THREADS=1 "${pin[@]}" "$silodyn" "${args[@]}" \
          >"$dir/out.txt" 2>"$dir/err.txt" </dev/null); } 2>"$dir/time.txt"; then
    log "silodyn run $i failed; its stderr:"
    tail -n 20 "$dir/err.txt" >&2 || true
    keep_for_failure
    return 1
  fi
  local line
  line="$(grep -E '^[[:space:]]*\{' "$dir/out.txt" | tail -n 1 || true)"
  if [[ -z "$line" ]]; then
    log "silodyn run $i printed no JSON line; its stdout:"
    tail -n 20 "$dir/out.txt" >&2 || true
    keep_for_failure
    return 1
  fi
  printf '%s\n' "$line" >>"$samples"
  awk '{ print ($1 > 0) ? ($2 + $3) / $1 : "null" }' "$dir/time.txt" >>"$shares"
}

lig_samples="$tmp/liggghts_samples.jsonl"
sil_samples="$tmp/silodyn_samples.jsonl"
sil_shares="$tmp/silodyn_cpu_shares.txt"
: >"$lig_samples"
: >"$sil_samples"
: >"$sil_shares"

# --same-bed: silodyn's bed, saved by its first run, as a LIGGGHTS data file (atom_style
# granular: id type diameter density x y z; velocities: id vx vy vz wx wy wz).
bed_h5="$tmp/silodyn_bed.h5"
bed_data="$tmp/silodyn_bed.data"
# --bed FILE: a copy, so that no run writes to the caller's file
if [[ -n "$bed_given" ]]; then cp -- "$bed_given" "$bed_h5"; fi
convert_bed() {
  "$PY" - "$bed_h5" "$bed_data" "$length" <<'PYEOF' || { keep_for_failure; return 1; }
import sys
import h5py, numpy as np
src, dst, length = sys.argv[1], sys.argv[2], float(sys.argv[3])
with h5py.File(src, "r") as f:
    x = f["particles/position"][:]
    v = f["particles/velocity"][:]
    w = f["particles/angular_velocity"][:]
    r = f["particles/radius"][:]
    rho = f["materials/density"][:][f["particles/material"][:]]
lo, hi = (-length / 2, -1.0, -0.75), (length / 2, 1.0, 0.75)   # paper_bed.in's box
if np.any(x < np.array(lo)) or np.any(x > np.array(hi)):
    sys.exit(f"dem_vs_liggghts: silodyn's bed has particle centres outside the {length:g} x 2 x 1.5 m "
             "box (a bed of another --length?)")
with open(dst, "w") as o:
    o.write(f"silodyn settled bed from {src}\n\n{len(r)} atoms\n1 atom types\n\n"
            f"{lo[0]} {hi[0]} xlo xhi\n{lo[1]} {hi[1]} ylo yhi\n{lo[2]} {hi[2]} zlo zhi\n\nAtoms\n\n")
    for i in range(len(r)):
        o.write(f"{i + 1} 1 {2 * r[i]!r} {rho[i]!r} {x[i, 0]!r} {x[i, 1]!r} {x[i, 2]!r}\n")
    o.write("\nVelocities\n\n")
    for i in range(len(r)):
        o.write(f"{i + 1} {v[i, 0]!r} {v[i, 1]!r} {v[i, 2]!r} {w[i, 0]!r} {w[i, 1]!r} {w[i, 2]!r}\n")
PYEOF
}

# One process at a time; LIGGGHTS and silodyn alternate so that a change in machine load
# is spread over both (with --same-bed silodyn goes first: it makes the bed).
for ((i = 1; i <= repeat; i++)); do
  if [[ "$same_bed" -eq 1 ]]; then
    run_silodyn "$i" "$sil_samples" "$sil_shares" || exit 1
    if [[ "$i" -eq 1 ]]; then convert_bed || exit 1; fi
    run_liggghts "$i" "$lig_samples" || exit 1
  else
    run_liggghts "$i" "$lig_samples" || exit 1
    if [[ "$liggghts_only" -eq 0 ]]; then
      run_silodyn "$i" "$sil_samples" "$sil_shares" || exit 1
    fi
  fi
done

lig_version="$(grep -m1 -o 'LIGGGHTS-PUBLIC [0-9.]*' "$tmp/liggghts_1/out.txt" | awk '{print $2}' || true)"
loadavg_end="$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || true)"

"$PY" - "$lig_samples" "$sil_samples" "$sil_shares" "$liggghts_only" "$seed" "$repeat" \
      "${lig_version:-unknown}" "$loadavg_start" "$loadavg_end" "$length" "$cpu" "$procs" <<'PYEOF'
import json, statistics, sys

lig_path, sil_path, sil_shares_path, lig_only, seed, repeat, version, load0, load1, length, cpu, procs = sys.argv[1:]
procs = int(procs)
lig_only = lig_only == "1"

def warn(msg):
    print(f"dem_vs_liggghts: WARNING: {msg}", file=sys.stderr)

def med(xs):
    return statistics.median(xs) if xs else None

lig = [json.loads(line) for line in open(lig_path) if line.strip()]
out = {
    "bench": "dem_vs_liggghts",
    "scene": f"paper bed: box {float(length):g}x2x1.5 m, r=0.0448 m, rho=2500, kn=kt=1.12e5 N/m, "
             "cn=ct=0.7 N s/m, mu=0.5, dt=1e-4 s, timed phase under body accel (0.45 g, 0, -g)",
    "box_length_m": float(length),
    "particles": lig[0]["particles"],
    "steps": lig[0]["steps"],
    "repeat": int(repeat),
    "threads": procs,
    "liggghts_mpi_ranks": procs,
    "pinned_cpu": int(cpu) if cpu else None,
    "loadavg_at_start": load0,
    "loadavg_at_end": load1,
    "liggghts_version": version,
    "bed": "silodyn" if all(s["bed_loaded"] for s in lig) else "own",
    "liggghts_seed": int(seed),
    "liggghts_neighbor_skin_m": 0.009,
    "liggghts_particle_steps_per_s": med([s["particle_steps_per_s"] for s in lig]),
    "liggghts_loop_time_s": med([s["loop_time_s"] for s in lig]),
    "liggghts_cog_x_shift_m": med([s["cog_x_shift_m"] for s in lig]),
    "liggghts_cog_x0_m": lig[0]["cog_x0_m"],
    "liggghts_settled": all(s["settled"] for s in lig),
    "liggghts_settle_steps": lig[0]["settle_steps"],
    "liggghts_settle_ke_trans_J": lig[0]["settle_ke_trans_J"],
    "liggghts_settle_ke_rot_J": lig[0]["settle_ke_rot_J"],
    "liggghts_neighbor_builds": lig[0]["neighbor_builds"],
    "liggghts_dangerous_builds": max(s["dangerous_builds"] or 0 for s in lig),
    "liggghts_samples_particle_steps_per_s": [s["particle_steps_per_s"] for s in lig],
    "liggghts_samples_loop_time_s": [s["loop_time_s"] for s in lig],
    "liggghts_samples_cog_x_shift_m": [s["cog_x_shift_m"] for s in lig],
    "liggghts_cpu_particle_steps_per_s": med([s["cpu_particle_steps_per_s"] for s in lig
                                              if s["cpu_particle_steps_per_s"]]),
    "liggghts_samples_cpu_particle_steps_per_s": [s["cpu_particle_steps_per_s"] for s in lig],
    "liggghts_samples_timed_cpu_s": [s["timed_cpu_s"] for s in lig],
    "liggghts_samples_process_cpu_share": [s["process_cpu_share"] for s in lig],
    "liggghts_samples_process_wall_s": [s["process_wall_s"] for s in lig],
}
if any(c is not None and c < 0.95 * procs for c in out["liggghts_samples_process_cpu_share"]):
    warn(f"a LIGGGHTS run got less than 95 % of {procs} core(s) (process_cpu_share): other work "
         "was competing for the CPU and its loop time is suspect")
if not out["liggghts_settled"]:
    warn("the LIGGGHTS bed did not reach the kinetic-energy tolerance within the settle "
         "limit (settle_max in paper_bed.in); the timed phase started from a moving bed")
if out["liggghts_dangerous_builds"]:
    warn("LIGGGHTS reported dangerous neighbour-list builds in the timed phase")

if lig_only:
    out.update(silodyn_skipped=True, silodyn_particle_steps_per_s=None,
               silodyn_cog_x_shift_m=None, ratio_silodyn_over_liggghts=None)
else:
    sil = []
    for line in open(sil_path):
        try:
            sil.append(json.loads(line))
        except json.JSONDecodeError as e:
            sys.exit(f"dem_vs_liggghts: silodyn printed a line that is not JSON ({e}): {line!r}")
    for k in ("particles", "steps", "threads", "wall_s", "particle_steps_per_s", "cog_x_shift_m"):
        if any(k not in s for s in sil):
            sys.exit(f"dem_vs_liggghts: silodyn's JSON line lacks '{k}': {sil[0]!r}")
    if any(s["particles"] != out["particles"] or s["steps"] != out["steps"] for s in sil):
        warn(f"silodyn ran {sil[0]['particles']} particles x {sil[0]['steps']} steps, LIGGGHTS "
             f"{out['particles']} x {out['steps']}: the scenes differ")
    if any(int(s["threads"]) != procs for s in sil):
        warn(f"silodyn reports threads != {procs}")
    sp = med([float(s["particle_steps_per_s"]) for s in sil])
    out.update(
        silodyn_skipped=False,
        silodyn_particles=sil[0]["particles"],
        silodyn_steps=sil[0]["steps"],
        silodyn_threads=sil[0]["threads"],
        silodyn_contact_precision=sil[0].get("contact_precision", "double"),
        silodyn_particle_steps_per_s=sp,
        silodyn_wall_s=med([float(s["wall_s"]) for s in sil]),
        silodyn_cog_x_shift_m=med([float(s["cog_x_shift_m"]) for s in sil]),
        silodyn_samples_particle_steps_per_s=[float(s["particle_steps_per_s"]) for s in sil],
        silodyn_samples_wall_s=[float(s["wall_s"]) for s in sil],
        silodyn_samples_cog_x_shift_m=[float(s["cog_x_shift_m"]) for s in sil],
        silodyn_samples_process_cpu_share=[json.loads(l) for l in open(sil_shares_path)
                                           if l.strip()],
        ratio_silodyn_over_liggghts=sp / out["liggghts_particle_steps_per_s"],
        # run i of each code, taken one after the other: with --cpu on one core's speed level
        ratio_pairs=[float(s["particle_steps_per_s"]) / l["particle_steps_per_s"]
                     for s, l in zip(sil, lig)],
    )
    out["ratio_pairs_median"] = med(out["ratio_pairs"])
    shares = [c for c in out["silodyn_samples_process_cpu_share"] if c is not None]
    if any(c > procs + 0.1 for c in shares):
        warn(f"silodyn used more than {procs} core(s) (process_cpu_share > {procs}.1) despite --threads {procs}")
    if any(c < 0.95 * procs for c in shares):
        warn(f"a silodyn run got less than 95 % of {procs} core(s): other work was competing for the CPU")
print(json.dumps(out))
PYEOF
