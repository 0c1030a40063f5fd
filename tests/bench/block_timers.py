#!/usr/bin/env python3
"""block_timers.py -- read the stderr summaries of the SILODYN_STEP_TIMERS build.

Usage:
  tests/bench/block_timers.py RUN.err [RUN.err ...]
      each run: its chunks, each chunk's mean force and move part per block away from the
      chunks' common faces (two blocks from each end of a chunk left out), and the face
      blocks' extra time over that mean
  tests/bench/block_timers.py --swapped A.err B.err
      two two-thread runs with the threads' cores swapped (SILODYN_PIN_CALLER=0
      SILODYN_PIN_HELPERS=1, then 1 and 0): the helper's interior blocks over the caller's,
      per part, as the geometric mean of the two runs, in which the cores' speeds cancel
  tests/bench/block_timers.py --base ONE.err RUN.err
      per block, RUN's force and move parts over ONE's (say a one-thread run)
  tests/bench/block_timers.py --cores ONE0.err ONE1.err RUN.err
      a two-thread run with the caller pinned to CPU 0 and the helper to CPU 1
      (SILODYN_PIN_CALLER=0 SILODYN_PIN_HELPERS=1) against one-thread runs pinned to each
      (taskset -c 0, taskset -c 1): per block, the microseconds its force and move parts take
      over the same block on one thread on the CPU that ran it, and each chunk's totals

  tests/bench/block_timers.py --sweeps ONE.csv [TWO.csv]
      the per-sweep rows (SILODYN_STEP_TIMERS_CSV=FILE) of a one-thread and a two-thread run:
      a step's time as sweep, rebuilds (gaps between sweeps over 100 us) and other gaps; the
      slow sweeps (over 1.12 times the median: how often, how much longer); with two chunks,
      when each ends, how often the last ends last, the helper's start and the join; with
      both files, the two-thread step against half the one-thread one (engine/dem/README.md,
      "Session 22")

The summary is what `build-timers/bin/silodyn bench dem ... 2> RUN.err` prints
(engine/dem/step_timers.hpp; tests/bench/README.md, "Where a step's time goes").
Exit 0 ok, 1 a file without the summary (or the rows), 2 bad usage.
"""
import math
import sys


def parse(path):
    parts, first = {}, None
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line.startswith("chunks of the last sweep"):
                first = [int(x) for x in line.split(":", 1)[1].split()]
            for key, name in (("per block, force part,", "force"), ("per block, move part,", "move")):
                if line.startswith(key):
                    parts[name] = [float(x.split(":")[1]) for x in line.split("sweeps:", 1)[1].split()]
    if first is None or len(parts) != 2:
        sys.exit(f"block_timers: {path} has no step-timers summary (the SILODYN_STEP_TIMERS build's stderr)")
    return first, parts


def interior(first, c):
    b0, b1 = first[c], first[c + 1]
    inner = list(range(b0 + 2, b1 - 2))
    return inner if inner else list(range(b0, b1))


def mean(v, idx):
    return sum(v[k] for k in idx) / len(idx)


def summary(path):
    first, parts = parse(path)
    nc = len(first) - 1
    print(f"{path}: {nc} chunk(s), first blocks {first[:-1]}, {first[-1]} blocks")
    for c in range(nc):
        idx = interior(first, c)
        f, m = mean(parts["force"], idx), mean(parts["move"], idx)
        print(f"  chunk {c}: interior force {f:.2f} us, move {m:.2f} us per block ({len(idx)} blocks)")
    for c in range(1, nc):
        face = range(max(0, first[c] - 2), min(first[-1], first[c] + 2))
        extra = 0.0
        for k in face:
            own = next(q for q in range(nc) if first[q] <= k < first[q + 1])
            idx = interior(first, own)
            extra += parts["force"][k] + parts["move"][k] - mean(parts["force"], idx) - mean(parts["move"], idx)
        print(f"  face {c - 1}|{c}: blocks {face.start}-{face.stop - 1} take {extra:.1f} us per sweep over their chunks' interior")


def helper_over_caller(path):
    first, parts = parse(path)
    if len(first) != 3:
        sys.exit(f"block_timers: {path} is not a two-chunk run")
    return {p: mean(parts[p], interior(first, 1)) / mean(parts[p], interior(first, 0)) for p in parts}


def cores(one0, one1, run):
    first, two = parse(run)
    if len(first) != 3:
        sys.exit(f"block_timers: {run} is not a two-chunk run")
    ones = (parse(one0)[1], parse(one1)[1])
    nb = first[-1]
    if any(len(o["force"]) != nb for o in ones):
        sys.exit("block_timers: the one-thread runs have another number of blocks than the two-thread run")
    print(f"{run}: chunks at blocks {first[:-1]}, {nb} blocks; per block, force / move over one thread on its CPU (us)")
    for c in range(2):
        one, total2, total1 = ones[c], 0.0, 0.0
        for k in range(first[c], first[c + 1]):
            df, dm = two["force"][k] - one["force"][k], two["move"][k] - one["move"][k]
            total2 += two["force"][k] + two["move"][k]
            total1 += one["force"][k] + one["move"][k]
            print(f"  block {k} (chunk {c}): {df:+.2f} / {dm:+.2f}")
        print(f"  chunk {c}: {total2:.1f} us on two threads, {total1:.1f} on one ({total2 - total1:+.1f})")


def sweeps(path):
    """A per-sweep CSV's figures, per step in us (the first sweep, the bed's first, left out)."""
    import csv
    import statistics as st
    with open(path) as f:
        rows = list(csv.DictReader(f))[1:]
    if not rows or "sweep_us" not in rows[0]:
        sys.exit(f"block_timers: {path} has no per-sweep rows (SILODYN_STEP_TIMERS_CSV's file)")
    n = len(rows)
    sw = [float(r["sweep_us"]) for r in rows]
    gap = [float(r["gap_us"]) for r in rows]
    rebuilds = [g for g in gap if g > 100.0]
    med = st.median(sw)
    t, slow = 0.0, []  # (time at the sweep's start, its excess over the median)
    for s, g in zip(sw, gap):
        t += g
        if s > 1.12 * med:
            slow.append((t, s - med))
        t += s
    out = {"sweeps": n, "sweep_mean": st.mean(sw), "sweep_median": med,
           "rebuild": sum(rebuilds) / n, "rebuilds": len(rebuilds),
           "rebuild_each": st.mean(rebuilds) if rebuilds else 0.0,
           "other_gaps": (sum(gap) - sum(rebuilds)) / n, "step": (sum(sw) + sum(gap)) / n,
           "slow_per_ms": len(slow) / (t / 1000.0), "slow_excess_median": st.median([e for _, e in slow]) if slow else 0.0,
           "slow_per_sweep": sum(e for _, e in slow) / n}
    intervals = [b[0] - a[0] for a, b in zip(slow, slow[1:])]
    out["slow_interval_median"] = st.median(intervals) if intervals else 0.0
    if rows[0].get("start1_us"):
        end = [[float(r[f"start{c}_us"]) + float(r[f"work{c}_us"]) for r in rows] for c in (0, 1)]
        out["end0_median"], out["end1_median"] = st.median(end[0]), st.median(end[1])
        out["last_ends_last"] = sum(b > a for a, b in zip(*end)) / n
        out["start_lag_median"] = st.median([float(r["start1_us"]) - float(r["start0_us"]) for r in rows])
        out["join_median"] = st.median([s - max(a, b) for s, a, b in zip(sw, *end)])
    print(f"{path}: {n} sweeps; per step {out['step']:.1f} us = sweep {out['sweep_mean']:.1f} (median "
          f"{med:.1f}) + rebuilds {out['rebuild']:.2f} ({out['rebuilds']} of {out['rebuild_each']:.0f} us) + "
          f"other gaps {out['other_gaps']:.2f}")
    print(f"  slow sweeps: {out['slow_per_ms']:.2f} per ms, median interval {out['slow_interval_median']:.0f} us, "
          f"{out['slow_excess_median']:.1f} us longer (median), {out['slow_per_sweep']:.2f} us per sweep")
    if "end0_median" in out:
        print(f"  chunk ends (medians) {out['end0_median']:.1f} and {out['end1_median']:.1f} us; the second last in "
              f"{100 * out['last_ends_last']:.0f} % of sweeps; helper starts {out['start_lag_median']:.2f} us after "
              f"the caller; end seen {out['join_median']:.2f} us after the last chunk's")
    return out


def main(argv):
    if 2 <= len(argv) <= 3 and argv[0] == "--sweeps":
        runs = [sweeps(p) for p in argv[1:]]
        if len(runs) == 2:
            one, two = runs
            for k in ("sweep_mean", "slow_per_sweep", "rebuild", "other_gaps", "step"):
                print(f"  {k}: one thread {one[k]:.2f}, half {one[k] / 2:.2f}, two threads {two[k]:.2f} "
                      f"({two[k] - one[k] / 2:+.2f})")
            print(f"  speed-up {one['step'] / two['step']:.3f}; 1.85x needs {one['step'] / 1.85:.1f} us a step")
        return 0
    if len(argv) == 3 and argv[0] == "--swapped":
        a, b = helper_over_caller(argv[1]), helper_over_caller(argv[2])
        for p in ("force", "move"):
            print(f"{p} part: helper / caller {math.sqrt(a[p] * b[p]):.3f} (runs: {a[p]:.3f}, {b[p]:.3f})")
        return 0
    if len(argv) == 3 and argv[0] == "--base":
        _, base = parse(argv[1])
        first, run = parse(argv[2])
        for k in range(min(len(base["force"]), len(run["force"]))):
            print(f"  block {k}: force {run['force'][k] / base['force'][k]:.3f}, move {run['move'][k] / base['move'][k]:.3f}")
        return 0
    if len(argv) == 4 and argv[0] == "--cores":
        cores(*argv[1:])
        return 0
    if not argv or argv[0].startswith("-"):
        print(__doc__, file=sys.stderr)
        return 2
    for path in argv:
        summary(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
