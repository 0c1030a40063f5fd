#!/usr/bin/python3
"""studies/plot.py on the synthetic results file (tests/data/make_synthetic_results.py).

Runs with /usr/bin/python3 (Debian's h5py, numpy, matplotlib); no pytest. CTest runs it with
SILODYN_SOURCE_DIR set to the repository root (default: this file's parent directory's parent).
"""
import os
import subprocess
import sys
import tempfile
from pathlib import Path

SOURCE = Path(os.environ.get("SILODYN_SOURCE_DIR", Path(__file__).resolve().parent.parent))
PLOT = SOURCE / "studies" / "plot.py"
sys.dont_write_bytecode = True  # no __pycache__ in the source tree
sys.path.insert(0, str(SOURCE / "tests" / "data"))
import make_synthetic_results  # noqa: E402

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
failures = []


def check(condition, message):
    if not condition:
        failures.append(message)
        print("FAIL:", message)


def plot(*args):
    r = subprocess.run([sys.executable, str(PLOT), *map(str, args)], capture_output=True, text=True, timeout=300)
    return r.returncode, r.stdout, r.stderr


def check_pngs(outdir, expected, stdout):
    written = sorted(p.name for p in outdir.glob("*.png"))
    check(written == sorted(expected), f"{outdir}: wrote {written}, expected {sorted(expected)}")
    for name in expected:
        path = outdir / name
        data = path.read_bytes() if path.is_file() else b""
        check(len(data) > 1000 and data.startswith(PNG_SIGNATURE), f"{path}: not a non-empty PNG")
        check(str(path) in stdout, f"{path} not printed")


with tempfile.TemporaryDirectory() as tmp:
    tmp = Path(tmp)
    results = tmp / "synthetic.h5"
    make_synthetic_results.write(str(results))

    # Every case, default output directory beside the file; the failed case has no series.
    code, out, err = plot(results)
    check(code == 0, f"plot.py exit {code}: {err}")
    check_pngs(tmp / "synthetic_plots", ["LC1-granular.png", "LC1-rigid.png", "ISO1-rigid.png",
                                         "compare_braking.png", "compare_lane_change.png", "metrics.png"], out)
    check("LC1-broken" in out, "no note about the skipped failed case")

    # --cases and -o.
    code, out, err = plot(results, "-o", tmp / "lc1", "--cases", "LC1-*")
    check(code == 0, f"plot.py --cases exit {code}: {err}")
    check_pngs(tmp / "lc1", ["LC1-granular.png", "LC1-rigid.png", "compare_braking.png", "metrics.png"], out)

    # studies/tables.py: the README's tables, one per maneuver in the file, in case order; a
    # rigid case has no cargo shift ("–"), the failed case no metrics (left out).
    tables = subprocess.run([sys.executable, str(PLOT.parent / "tables.py"), str(results)],
                            capture_output=True, text=True, timeout=120)
    check(tables.returncode == 0, f"tables.py exit {tables.returncode}: {tables.stderr}")
    blocks = tables.stdout.strip().split("\n\n")
    check(len(blocks) == 2, f"tables.py: {len(blocks)} tables, expected braking and lane change:\n{tables.stdout}")
    if len(blocks) == 2:
        braking, lane = (b.splitlines() for b in blocks)
        check(braking[0].startswith("| case | stopping_distance [m] |"), f"braking header: {braking[0]}")
        check([r.split(" | ")[0] for r in braking[2:]] == ["| LC1-granular", "| LC1-rigid"],
              f"braking rows: {braking[2:]}")
        check(braking[3].split(" | ")[6] == "–", f"the rigid case's cargo shift: {braking[3]}")
        check(lane[0].startswith("| case | peak_roll_angle [deg] |") and lane[2].startswith("| ISO1-rigid |"),
              f"lane-change table: {lane}")
    # A braking case that did not stop has no stopping_distance: it stays in the table with "–"
    # (the table used to be keyed on that metric and dropped it).
    import shutil
    import h5py
    nostop = tmp / "nostop.h5"
    shutil.copy(results, nostop)
    with h5py.File(nostop, "r+") as f:
        del f["cases/LC1-rigid/metrics/stopping_distance"]
    t2 = subprocess.run([sys.executable, str(PLOT.parent / "tables.py"), str(nostop)],
                        capture_output=True, text=True, timeout=120)
    rows = [r for r in t2.stdout.splitlines() if r.startswith("| LC1-rigid |")]
    check(t2.returncode == 0 and len(rows) == 1 and rows[0].split(" | ")[1] == "–",
          f"tables.py with a braking case that did not stop: {t2.stdout} {t2.stderr}")
    bad_tables = subprocess.run([sys.executable, str(PLOT.parent / "tables.py"), str(tmp / "missing.h5")],
                                capture_output=True, text=True, timeout=60)
    check(bad_tables.returncode == 2 and "missing.h5" in bad_tables.stderr, f"tables.py on a missing file: {bad_tables}")

    # Not a results file, missing file: exit 2 with a message.
    (tmp / "notes.txt").write_text("not HDF5\n")
    import h5py
    with h5py.File(tmp / "other.h5", "w") as f:
        f.attrs["format"] = "something-else"
    for bad in (tmp / "notes.txt", tmp / "other.h5", tmp / "missing.h5"):
        code, out, err = plot(bad, "-o", tmp / "bad")
        check(code == 2 and str(bad) in err, f"{bad.name}: exit {code}, stderr {err!r} (expected 2 and a message)")
    check(not (tmp / "bad").exists() or not any((tmp / "bad").iterdir()), "wrote plots for a bad file")

    # An output path that cannot be a directory: exit 2 and a message (a traceback before).
    (tmp / "a_file").write_text("x")
    for out_path in (tmp / "a_file", tmp / "a_file" / "below"):
        code, out, err = plot(results, "-o", out_path)
        check(code == 2 and "-o" in err and "Traceback" not in err, f"-o {out_path}: exit {code}, {err[-300:]!r}")
    # Only a case without series or metrics (the failed one): nothing to plot, exit 1 (it was 0).
    code, out, err = plot(results, "-o", tmp / "broken", "--cases", "LC1-broken")
    check(code == 1 and "nothing to plot" in err, f"--cases LC1-broken: exit {code}, {err!r}")

    # lock_margin.py: a missing or non-HDF5 file is exit 2 with a message (a traceback before).
    for bad in (tmp / "notes.txt", tmp / "missing.h5"):
        r = subprocess.run([sys.executable, str(PLOT.parent / "lock_margin.py"), str(bad)], capture_output=True,
                           text=True, timeout=60)
        check(r.returncode == 2 and str(bad) in r.stderr and "Traceback" not in r.stderr,
              f"lock_margin.py {bad.name}: exit {r.returncode}, {r.stderr[-300:]!r}")
    r = subprocess.run([sys.executable, str(PLOT.parent / "tables.py"), "--help"], capture_output=True, text=True,
                       timeout=60)
    check(r.returncode == 0 and "Usage:" in r.stdout, f"tables.py --help: exit {r.returncode}, {r.stdout[:200]!r}")

print("FAILED" if failures else "ok", f"({len(failures)} failure(s))" if failures else "")
sys.exit(1 if failures else 0)
