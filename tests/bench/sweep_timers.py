#!/usr/bin/env python3
"""sweep_timers.py -- where a two-thread DEM step waits, from the per-sweep CSV of the
SILODYN_STEP_TIMERS build (SILODYN_STEP_TIMERS_CSV=FILE; tests/bench/README.md).

Usage: /usr/bin/python3 tests/bench/sweep_timers.py FILE.csv
Prints one JSON line: the sweep's mean and median (us), each chunk's mean work, how far apart
the two chunks end (mean, median), the correlation of the chunks' work, the lag-1
autocorrelation of their end difference, and what a scheme letting the chunks run up to a step
apart would give from the same per-step times (`decoupled_gain`; a model: a chunk's first step
waits for the next chunk's first moves of the step before, taken at 20 % of its work; the second
chunk's first moves wait for the first chunk's early forces, 25 % of its work; gaps over 50 us,
the rebuilds, are barriers). Two chunks only. Exit 0 ok, 2 bad usage or input.
"""
import csv
import json
import statistics as st
import sys


def corr(x, y):
    mx, my, sx, sy = st.mean(x), st.mean(y), st.pstdev(x), st.pstdev(y)
    if sx == 0 or sy == 0:
        return 0.0
    return sum((a - mx) * (b - my) for a, b in zip(x, y)) / len(x) / sx / sy


def main():
    if len(sys.argv) != 2:
        print(__doc__.strip().split("\n\n")[1], file=sys.stderr)
        return 2
    try:
        rows = list(csv.DictReader(open(sys.argv[1])))
        col = lambda k: [float(r[k]) for r in rows]
        sweep, gap = col("sweep_us"), col("gap_us")
        s0, w0, s1, w1 = col("start0_us"), col("work0_us"), col("start1_us"), col("work1_us")
    except (OSError, KeyError, ValueError) as e:
        print(f"sweep_timers: cannot read two chunks from {sys.argv[1]}: {e}", file=sys.stderr)
        return 2
    if len(rows) < 3:
        print("sweep_timers: fewer than 3 sweeps", file=sys.stderr)
        return 2
    d = [(a + b) - (c + e) for a, b, c, e in zip(s0, w0, s1, w1)]
    # the decoupled model
    t0 = t1 = lm_prev = 0.0
    for k in range(len(rows)):
        if gap[k] > 50.0:
            t0 = t1 = max(t0, t1) + gap[k]
        else:
            t0 += gap[k]  # the main thread's serial part
        start0 = max(t0, lm_prev)
        early0 = start0 + 0.25 * w0[k]
        lm = max(t1 + 0.2 * w1[k], early0) + 0.05 * w1[k]
        t0, t1, lm_prev = start0 + w0[k], max(t1 + w1[k], lm), lm
    synced = sum(sweep) + sum(gap)
    print(json.dumps({
        "sweeps": len(rows),
        "sweep_mean_us": st.mean(sweep), "sweep_median_us": st.median(sweep),
        "chunk0_work_mean_us": st.mean(w0), "chunk1_work_mean_us": st.mean(w1),
        "end_difference_mean_abs_us": st.mean(abs(x) for x in d),
        "end_difference_median_abs_us": st.median(abs(x) for x in d),
        "work_correlation": corr(w0, w1),
        "end_difference_autocorrelation_lag1": corr(d[:-1], d[1:]),
        "decoupled_gain": synced / max(t0, t1),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
