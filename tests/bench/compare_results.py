#!/usr/bin/env python3
"""compare_results.py -- how far two results files of the same study differ (two builds, or a
change that alters the last bits): the datasets equal to the bit, and for each summary metric the
largest absolute and relative difference over the cases (wall time and throughput left out).

Usage: /usr/bin/python3 tests/bench/compare_results.py A.h5 B.h5
  e.g. build/bin/silodyn run studies/paper_braking.json -o /tmp/new.h5, the same with the old
  binary to /tmp/old.h5, then compare_results.py /tmp/old.h5 /tmp/new.h5
Prints one JSON line. Exit 0 ok (whether or not they differ), 2 bad usage or input.
"""
import json
import sys

import h5py
import numpy as np

SKIP = {"wall_time_s", "particle_steps_per_s"}


def datasets(f):
    out = []
    f.visit(lambda n: out.append(n) if isinstance(f[n], h5py.Dataset) else None)
    return out


def same(x, y):
    if isinstance(x, np.ndarray) and x.dtype.kind == "f":
        return x.shape == y.shape and np.array_equal(x, y, equal_nan=True)
    return np.array_equal(x, y)


def main():
    if len(sys.argv) != 3:
        print(__doc__.strip().split("\n\n")[1], file=sys.stderr)
        return 2
    try:
        a, b = h5py.File(sys.argv[1], "r"), h5py.File(sys.argv[2], "r")
    except OSError as e:
        print(f"compare_results: {e}", file=sys.stderr)
        return 2
    names = datasets(a)
    equal, differ, missing = 0, [], [n for n in names if n not in b]
    for n in names:
        if n in b:
            if same(a[n][()], b[n][()]):
                equal += 1
            else:
                differ.append(n)
    metrics = {}
    if "study/summary" in a and "study/summary" in b:
        sa, sb = a["study/summary"][()], b["study/summary"][()]
        for f in sa.dtype.names:
            if f in SKIP or sa[f].dtype.kind != "f" or f not in sb.dtype.names:
                continue
            x, y = sa[f], sb[f]
            ok = np.isfinite(x) & np.isfinite(y)
            if not ok.any():
                continue
            dif = np.abs(x[ok] - y[ok])
            scale = np.maximum(np.abs(x[ok]), np.abs(y[ok]))
            rel = np.where(scale > 0, dif / np.where(scale > 0, scale, 1), 0.0)
            metrics[f] = {"max_abs": float(dif.max()), "max_rel": float(rel.max())}
    print(json.dumps({"datasets_equal": equal, "datasets_differing": differ,
                      "missing_in_b": missing, "summary": metrics}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
