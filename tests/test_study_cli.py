#!/usr/bin/python3
"""The silodyn command line end to end: run, inspect, shards and merge, signals, validate.

Runs with Debian's /usr/bin/python3 (h5py, numpy), unittest only. CTest sets SILODYN_BIN (the
silodyn executable) and SILODYN_SOURCE_DIR (the repository root). Every run writes into a
temporary directory and uses --no-cache, with SILODYN_CACHE_DIR pointed at a temporary
directory as well, so nothing touches ~/.cache.

The study is tests/data/tiny_study.json: four small braking cases (granular, rigid, empty,
and `unsettled`, which fails on purpose). The signal tests run studies/quick_braking.json
(a few seconds of work). The whole file takes about 10-15 s on 2 cores.
"""
import datetime
import json
import math
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import unittest
from pathlib import Path

import h5py
import numpy as np

sys.dont_write_bytecode = True

if not os.environ.get("SILODYN_BIN"):
    sys.exit("test_study_cli.py: SILODYN_BIN is not set (the silodyn executable; ctest sets it: "
             "ctest --test-dir BUILD -R py_test_study_cli)")
BIN = Path(os.environ["SILODYN_BIN"]).resolve()
if not (BIN.is_file() and os.access(BIN, os.X_OK)):
    sys.exit(f"test_study_cli.py: SILODYN_BIN={BIN} is not an executable file")
SOURCE = Path(os.environ.get("SILODYN_SOURCE_DIR", Path(__file__).resolve().parent.parent))
TINY = SOURCE / "tests" / "data" / "tiny_study.json"
QUICK = SOURCE / "studies" / "quick_braking.json"

CASES = ["granular", "rigid", "empty", "unsettled"]  # tiny_study.json, in case order
WHEELS = ["FL", "FR", "RL", "RR"]
SERIES_GROUPS = ("vehicle", "wheels", "cargo")
# schemas/results.md: the fields that measure the run rather than the physics.
TIMING_ROOT_ATTRS = {"created_utc"}
TIMING_CASE_ATTRS = {"wall_time_s", "maneuver_wall_time_s", "particle_steps_per_s"}
TIMING_SUMMARY_FIELDS = {"wall_time_s", "particle_steps_per_s"}

VEHICLE_SERIES = {"position": (2, "m"), "speed": (None, "m/s"), "acceleration": (2, "m/s^2"),
                  "attitude": (3, "rad"), "yaw_rate": (None, "rad/s"), "steer": (None, "rad")}
WHEEL_SERIES = {"Fz": "N", "Fx": "N", "Fy": "N", "omega": "rad/s", "slip_x": "1", "brake_torque": "N m"}
BRAKING_METRICS = {"stopping_distance": "m", "distance": "m", "stopping_time": "s", "mfdd": "m/s^2",
                   "peak_deceleration": "m/s^2", "rear_axle_locked": "1", "front_axle_locked": "1",
                   "min_rear_normal_load": "N", "min_front_normal_load": "N", "peak_pitch_angle": "rad"}
GRANULAR_METRICS = {"cargo_cog_x_shift": "m", "cargo_cog_y_shift": "m", "max_overlap_fraction": "1"}

TMP = None  # module temporary directory (setUpModule)
ENV = None  # the environment of every silodyn run
SINGLE = None  # the tiny study's results file, run once for tests 1-3
SINGLE_RUN = None  # its CompletedProcess


def silodyn(*args, timeout=120):
    return subprocess.run([str(BIN), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env=ENV, cwd=TMP, stdin=subprocess.DEVNULL)


def describe(r):
    return f"exit {r.returncode}\n--- stdout\n{r.stdout[-3000:]}\n--- stderr\n{r.stderr[-3000:]}"


def text(v):
    return v.decode() if isinstance(v, bytes) else str(v)


def is_scale(ds):
    return text(ds.attrs.get("CLASS", b"")) == "DIMENSION_SCALE"


def setUpModule():
    global TMP, ENV, SINGLE, SINGLE_RUN
    TMP = Path(tempfile.mkdtemp(prefix="silodyn_cli_test_"))
    ENV = dict(os.environ)
    ENV["SILODYN_CACHE_DIR"] = str(TMP / "env_cache")  # if anything ignored --no-cache
    SINGLE = TMP / "tiny.h5"
    t0 = time.monotonic()
    SINGLE_RUN = silodyn("run", TINY, "-o", SINGLE, "--progress", "none", "--no-cache")
    print(f"[tiny study: {time.monotonic() - t0:.2f} s]", file=sys.stderr)


def tearDownModule():
    if TMP is not None:
        shutil.rmtree(TMP, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# 1. End to end: the tiny study's results file against schemas/results.md
# ---------------------------------------------------------------------------------------------
class TinyStudyFile(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        if not SINGLE.is_file():
            raise unittest.SkipTest(f"the tiny study wrote no file: {describe(SINGLE_RUN)}")
        cls.f = h5py.File(SINGLE, "r")

    @classmethod
    def tearDownClass(cls):
        cls.f.close()

    def case(self, name):
        return self.f["cases"][name]

    def test_exit_code_and_output(self):
        self.assertEqual(SINGLE_RUN.returncode, 1, "one case fails on purpose: exit 1\n" + describe(SINGLE_RUN))
        self.assertIn(f"results: {SINGLE}", SINGLE_RUN.stdout)
        for name in CASES:
            self.assertIn(name, SINGLE_RUN.stdout)
        self.assertFalse((TMP / "env_cache").exists(), "--no-cache wrote into SILODYN_CACHE_DIR")
        leftovers = sorted(p.name for p in TMP.iterdir() if p.name.startswith("tiny") and p.name != "tiny.h5")
        self.assertEqual(leftovers, [], "temporary files left beside the results file")

    def test_root_attributes(self):
        a = self.f.attrs
        self.assertEqual(text(a["format"]), "silodyn-results")
        self.assertEqual(int(a["format_version"]), 1)
        self.assertTrue(np.issubdtype(a["format_version"].dtype, np.integer))
        self.assertRegex(text(a["silodyn_version"]), r"^\d+\.\d+\.\d+")
        created = text(a["created_utc"])
        self.assertRegex(created, r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ$")
        t = datetime.datetime.strptime(created, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=datetime.timezone.utc)
        age = abs((datetime.datetime.now(datetime.timezone.utc) - t).total_seconds())
        self.assertLess(age, 3600, f"created_utc {created} is not about now")
        self.assertEqual(text(a["study_name"]), "tiny")
        self.assertEqual(int(a["case_count"]), 4)
        self.assertNotIn("shard", a, "a whole-study file has no shard attribute")
        self.assertEqual(set(self.f.keys()), {"study", "cases"})
        self.assertEqual(sorted(self.f["cases"].keys()), sorted(CASES))

    def test_definition(self):
        ds = self.f["study/definition"]
        self.assertEqual(ds.shape, ())
        d = json.loads(text(ds[()]))
        self.assertEqual(d["name"], "tiny")
        base = d["base"]
        # Defaults filled in (schemas/study.md).
        self.assertEqual(base["solver"]["dem_dt_s"], 1e-4)
        self.assertEqual(base["solver"]["truck_dt_s"], 1e-3)
        self.assertEqual(base["solver"]["macro_steps"], 1)
        self.assertIn("settle", base["solver"])
        self.assertEqual(base["cargo"]["material"]["k_n_N_m"], 1.12e5)
        self.assertEqual(base["cargo"]["material"]["mu"], 0.5)
        self.assertEqual(base["maneuver"]["max_time_s"], 15)
        # The vehicle as read from studies/vehicles/paper_truck.json (the default), not its name.
        with open(SOURCE / "studies" / "vehicles" / "paper_truck.json") as vf:
            self.assertEqual(base["vehicle"], json.load(vf))
        # What the file said.
        self.assertEqual(base["cargo"]["particles"], 150)
        self.assertEqual(base["tank"]["preset"], "box-2")
        self.assertEqual([c["name"] for c in d["sweep"]["cases"]], CASES)

    def test_summary(self):
        ds = self.f["study/summary"]
        names = ds.dtype.names
        self.assertEqual(names[:5], ("name", "status", "wall_time_s", "particle_steps_per_s", "simulated_time_s"))
        for field in names[2:]:
            self.assertEqual(ds.dtype[field], np.dtype("float64"), field)
        rows = ds[()]
        self.assertEqual([text(n) for n in rows["name"]], CASES, "one row per case, in case order")
        units = json.loads(text(ds.attrs["units"]))
        self.assertEqual(set(units), set(names[2:]), "units: one entry per number field")
        self.assertEqual(units["wall_time_s"], "s")
        metric_fields = names[5:]
        for name in BRAKING_METRICS:
            self.assertIn(name, metric_fields)
        for i, name in enumerate(CASES):
            g = self.case(name)
            self.assertEqual(text(rows["status"][i]), text(g.attrs["status"]), name)
            for field in ("wall_time_s", "particle_steps_per_s", "simulated_time_s"):
                self.assertEqual(rows[field][i], g.attrs[field], f"{name}: {field}")
            metrics = g["metrics"] if "metrics" in g else {}
            for m in metric_fields:
                v = rows[m][i]
                if m in metrics:
                    self.assertEqual(v, metrics[m][()], f"{name}: summary {m}")
                    self.assertEqual(units[m], text(metrics[m].attrs["units"]), m)
                else:
                    self.assertTrue(math.isnan(v), f"{name}: summary {m} = {v}, expected NaN (no such metric)")

    def test_case_attributes(self):
        for i, name in enumerate(CASES):
            g = self.case(name)
            a = g.attrs
            self.assertEqual(int(a["index"]), i, name)
            status = text(a["status"])
            self.assertIn(status, ("ok", "failed"), name)
            self.assertEqual(status, "failed" if name == "unsettled" else "ok", name)
            err = text(a["error"])
            if name == "unsettled":
                self.assertTrue(err.strip(), "the failed case says why")
                self.assertIn("overlap", err)
            else:
                self.assertEqual(err, "", name)
            params = json.loads(text(a["parameters"]))
            self.assertIsInstance(params, dict)
            scene = json.loads(text(a["scene"]))
            self.assertEqual(scene["solver"]["dem_dt_s"], 1e-4, f"{name}: scene with defaults filled")
            self.assertEqual(scene["tank"]["preset"], "box-2")
            components = json.loads(text(a["components"]))
            self.assertIsInstance(components, list)
            self.assertTrue(all(isinstance(c, str) for c in components))
            self.assertIn("truck", components)
            for k in ("wall_time_s", "particle_steps_per_s", "simulated_time_s"):
                self.assertEqual(a[k].dtype, np.dtype("float64"), f"{name}: {k}")
                self.assertTrue(math.isfinite(a[k]) and a[k] >= 0, f"{name}: {k} = {a[k]}")
            self.assertTrue(np.issubdtype(np.asarray(a["particles"]).dtype, np.integer))
        self.assertEqual(json.loads(text(self.case("granular").attrs["parameters"])), {})
        self.assertEqual(json.loads(text(self.case("rigid").attrs["parameters"])), {"/cargo/model": "rigid"})
        self.assertEqual(json.loads(text(self.case("empty").attrs["parameters"])), {"/cargo/model": "none"})
        for name, model in (("granular", "granular"), ("rigid", "rigid"), ("empty", "none")):
            self.assertEqual(json.loads(text(self.case(name).attrs["scene"]))["cargo"]["model"], model)
        self.assertEqual(int(self.case("granular").attrs["particles"]), 150)
        self.assertGreater(self.case("granular").attrs["particle_steps_per_s"], 0)
        for name in ("rigid", "empty"):
            self.assertEqual(int(self.case(name).attrs["particles"]), 0, name)
            self.assertEqual(self.case(name).attrs["particle_steps_per_s"], 0.0, name)

    def test_components(self):
        comp = {n: json.loads(text(self.case(n).attrs["components"])) for n in CASES}
        self.assertIn("cargo:rigid(settled_bed)", comp["rigid"])
        self.assertEqual([c for c in comp["rigid"] if c.startswith("dem:")], [], comp["rigid"])
        self.assertIn("dem:linear", comp["granular"])
        self.assertIn("cargo:granular", comp["granular"])
        self.assertIn("cargo:none", comp["empty"])
        self.assertEqual([c for c in comp["empty"] if c.startswith("dem:")], [], comp["empty"])

    def test_time_scale_and_series(self):
        for name in CASES:
            g = self.case(name)
            t_ds = g["time"]
            self.assertEqual(t_ds.dtype, np.dtype("float64"))
            self.assertEqual(t_ds.ndim, 1)
            self.assertEqual(text(t_ds.attrs["units"]), "s")
            self.assertTrue(h5py.h5ds.is_scale(t_ds.id), f"{name}/time is not a dimension scale")
            self.assertEqual(text(t_ds.attrs["CLASS"]), "DIMENSION_SCALE")
            self.assertEqual(text(t_ds.attrs["NAME"]), "time")
            t = t_ds[()]
            n = len(t)
            self.assertGreater(n, 0, name)
            self.assertTrue(np.all(np.isfinite(t)))
            self.assertTrue(np.all(np.diff(t) > 0), f"{name}: time not increasing")
            self.assertAlmostEqual(t[0], 0.01, delta=1e-9, msg=f"{name}: first row at t = interval")
            if n > 2:
                self.assertTrue(np.allclose(np.diff(t)[:-1], 0.01, atol=1e-9), f"{name}: sampling")
                self.assertLessEqual(np.diff(t)[-1], 0.01 + 1e-9)
            if text(g.attrs["status"]) == "ok":
                self.assertAlmostEqual(t[-1], g.attrs["simulated_time_s"], delta=1e-9,
                                       msg=f"{name}: last row is the final state")
            n_series = 0
            for group in SERIES_GROUPS:
                if group not in g:
                    continue
                for dname, ds in g[group].items():
                    if not isinstance(ds, h5py.Dataset) or is_scale(ds):
                        continue
                    n_series += 1
                    where = f"{name}/{group}/{dname}"
                    self.assertEqual(ds.dtype, np.dtype("float64"), where)
                    self.assertEqual(ds.shape[0], n, f"{where}: rows")
                    attached = [s.name for s in ds.dims[0].values()]
                    self.assertIn(t_ds.name, attached, f"{where}: time is not attached to dim 0")
                    self.assertTrue(h5py.h5ds.is_attached(ds.id, t_ds.id, 0), where)
            self.assertGreater(n_series, 0, name)

    def test_units_everywhere(self):
        for name in CASES:
            g = self.case(name)
            for group in SERIES_GROUPS + ("metrics",):
                if group not in g:
                    continue
                for dname, ds in g[group].items():
                    if isinstance(ds, h5py.Dataset) and not is_scale(ds):
                        self.assertIn("units", ds.attrs, f"{name}/{group}/{dname} has no units")
                        self.assertTrue(text(ds.attrs["units"]), f"{name}/{group}/{dname}: empty units")

    def test_vehicle_and_wheels_layout(self):
        for name in CASES:
            g = self.case(name)
            n = g["time"].shape[0]
            self.assertIn("vehicle", g, name)
            self.assertIn("wheels", g, name)
            for dname, (cols, units) in VEHICLE_SERIES.items():
                ds = g["vehicle"][dname]
                self.assertEqual(ds.shape, (n,) if cols is None else (n, cols), f"{name}/vehicle/{dname}")
                self.assertEqual(text(ds.attrs["units"]), units, f"{name}/vehicle/{dname}")
            for dname, units in WHEEL_SERIES.items():
                ds = g["wheels"][dname]
                self.assertEqual(ds.shape, (n, 4), f"{name}/wheels/{dname}")
                self.assertEqual([text(c) for c in ds.attrs["columns"]], WHEELS, f"{name}/wheels/{dname}")
                self.assertEqual(text(ds.attrs["units"]), units, f"{name}/wheels/{dname}")
                col = g["wheels"].get(f"{dname}_column")
                if col is not None:  # the column names as a dimension scale on dim 1 (for xarray)
                    self.assertEqual([text(c) for c in col[()]], WHEELS, f"{name}/wheels/{dname}_column")
                    self.assertTrue(h5py.h5ds.is_attached(ds.id, col.id, 1), f"{name}/wheels/{dname}_column")

    def test_cargo_groups(self):
        gran, rigid = self.case("granular"), self.case("rigid")
        self.assertNotIn("cargo", self.case("empty"), "cargo none: no cargo group")
        for name, g in (("granular", gran), ("rigid", rigid)):
            n = g["time"].shape[0]
            self.assertEqual(g["cargo/cog"].shape, (n, 3), name)
            self.assertEqual(text(g["cargo/cog"].attrs["units"]), "m")
            self.assertEqual(g["cargo/wrench"].shape, (n, 6), name)
            self.assertEqual([text(c) for c in g["cargo/wrench"].attrs["columns"]],
                             ["Fx", "Fy", "Fz", "Mx", "My", "Mz"])
            self.assertEqual(text(g["cargo/wrench"].attrs["units"]), "N, N m")
        for dname, units in (("kinetic_energy", "J"), ("contacts", "1")):
            self.assertIn(dname, gran["cargo"])
            self.assertEqual(gran["cargo"][dname].shape, (gran["time"].shape[0],))
            self.assertEqual(text(gran["cargo"][dname].attrs["units"]), units)
            self.assertNotIn(dname, rigid["cargo"], f"rigid cargo has no {dname}")
        self.assertTrue(np.all(gran["cargo/kinetic_energy"][()] >= 0))
        self.assertTrue(np.all(gran["cargo/contacts"][()] > 0), "a settled bed has contacts")

    def test_metrics(self):
        self.assertNotIn("metrics", self.case("unsettled"), "a failed case has no metrics")
        for name in ("granular", "rigid", "empty"):
            m = self.case(name)["metrics"]
            expected = dict(BRAKING_METRICS, **(GRANULAR_METRICS if name == "granular" else {}))
            for k, units in expected.items():
                self.assertIn(k, m, f"{name}: metric {k}")
                self.assertEqual(m[k].shape, (), f"{name}/{k}")
                self.assertEqual(m[k].dtype, np.dtype("float64"), f"{name}/{k}")
                self.assertEqual(text(m[k].attrs["units"]), units, f"{name}/{k}")
                self.assertTrue(text(m[k].attrs.get("description", "")), f"{name}/{k}: no description")
            if name != "granular":
                for k in GRANULAR_METRICS:
                    self.assertNotIn(k, m, f"{name}: {k} is for granular cargo only")
            for axle in ("rear", "front"):
                locked = m[f"{axle}_axle_locked"][()]
                self.assertIn(locked, (0.0, 1.0), f"{name}: {axle}_axle_locked")
                self.assertEqual(f"{axle}_lock_onset" in m, locked == 1.0,
                                 f"{name}: {axle}_lock_onset present exactly when locked")
            self.assertGreater(m["stopping_distance"][()], 0)
            self.assertGreater(m["mfdd"][()], 0)

    def test_no_nan_or_inf(self):
        def visit(path, obj):
            if isinstance(obj, h5py.Dataset) and obj.dtype.kind == "f":
                v = obj[()]
                self.assertTrue(np.all(np.isfinite(v)), f"cases/{path}: NaN or infinity")
        self.f["cases"].visititems(visit)

    def test_physics(self):
        gran, rigid = self.case("granular"), self.case("rigid")
        sd_g = gran["metrics/stopping_distance"][()]
        sd_r = rigid["metrics/stopping_distance"][()]
        self.assertLess(abs(sd_g - sd_r) / sd_r, 0.05,
                        f"stopping distances granular {sd_g:.4f} m, rigid {sd_r:.4f} m differ by more than 5 %")
        # Braking from 5 m/s at ~6 m/s^2: about 2 m of pure deceleration plus the brake build-up.
        self.assertTrue(1.5 < sd_r < 5.0, f"rigid stopping distance {sd_r}")
        for name in ("granular", "rigid", "empty"):
            g = self.case(name)
            v = g["vehicle/speed"][()]
            t = g["time"][()]
            torque = np.abs(g["wheels/brake_torque"][()])
            # The brake build-up ends when a wheel first reaches 95 % of its largest torque.
            built = int(np.argmax(np.any(torque >= 0.95 * torque.max(axis=0), axis=1)))
            self.assertLess(t[built], 0.8 * t[-1], f"{name}: brake build-up ends at {t[built]} s")
            rises = np.diff(v[built:])
            self.assertLessEqual(rises.max(initial=0.0), 1e-3,
                                 f"{name}: speed rises by {rises.max():.3g} m/s after t = {t[built]:.3f} s")
            self.assertAlmostEqual(v[0], 5.0, delta=0.05, msg=f"{name}: initial speed")
            self.assertLess(abs(v[-1]), 0.05, f"{name}: final speed {v[-1]} m/s")


# ---------------------------------------------------------------------------------------------
# 2. inspect
# ---------------------------------------------------------------------------------------------
class Inspect(unittest.TestCase):
    def setUp(self):
        if not SINGLE.is_file():
            self.skipTest("the tiny study wrote no file")

    def test_table(self):
        r = silodyn("inspect", SINGLE)
        self.assertEqual(r.returncode, 1, "a case failed: exit 1\n" + describe(r))
        lines = r.stdout.splitlines()
        self.assertIn("tiny", lines[0])
        for name in CASES:
            self.assertTrue(any(line.split()[:1] == [name] for line in lines), f"no table row for {name}\n{r.stdout}")
        self.assertIn("stopping_distance", r.stdout)
        self.assertIn("failed", r.stdout)

    def test_json(self):
        r = silodyn("inspect", "--json", SINGLE)
        self.assertEqual(r.returncode, 1, describe(r))
        j = json.loads(r.stdout)
        self.assertEqual(j["study"], "tiny")
        self.assertEqual(j["case_count"], 4)
        self.assertEqual(len(j["cases"]), 4)
        self.assertEqual([c["name"] for c in j["cases"]], CASES)
        self.assertEqual([c["status"] for c in j["cases"]], ["ok", "ok", "ok", "failed"])
        self.assertEqual(j["cases"][3]["metrics"], {})
        self.assertIn("stopping_distance", j["cases"][0]["metrics"])
        self.assertEqual(j["cases"][0]["metrics"]["stopping_distance"]["units"], "m")

    def test_missing_file(self):
        r = silodyn("inspect", TMP / "no_such_file.h5")
        self.assertNotEqual(r.returncode, 0)
        self.assertNotEqual(r.returncode, 1, "a missing file is not 'a case failed'")

    def test_damaged_files_end_in_a_message_not_a_signal(self):
        # Bytes damaged in place could crash libhdf5 inside the read, or after it had been
        # refused. inspect and merge read a file in a child first. (With the build before that,
        # 3d3169c, 3 of these 150 copies ended inspect by SIGSEGV: run this test with SILODYN_BIN
        # set to such a build to see them.)
        import random
        data = SINGLE.read_bytes()
        damaged = TMP / "damaged.h5"
        signals = []
        for seed in range(150):
            rnd = random.Random(seed)
            b = bytearray(data)
            for _ in range(20):
                b[rnd.randrange(len(b))] = rnd.randrange(256)
            damaged.write_bytes(bytes(b))
            r = subprocess.run([str(BIN), "inspect", str(damaged)], capture_output=True, timeout=60, env=ENV, cwd=TMP)
            if r.returncode not in (0, 1, 2):
                signals.append((seed, r.returncode, r.stderr[-200:]))
            elif r.returncode == 2:
                self.assertIn(str(damaged).encode(), r.stderr, f"seed {seed}: the message does not name the file")
        self.assertEqual(signals, [], "inspect ended by a signal (a negative code) on damaged files")
        r = subprocess.run([str(BIN), "merge", str(damaged), str(SINGLE), "-o", str(TMP / "merged_damaged.h5")],
                           capture_output=True, timeout=60, env=ENV, cwd=TMP)
        self.assertIn(r.returncode, (0, 2), r.stderr[-300:])


# ---------------------------------------------------------------------------------------------
# 3. Shards and merge
# ---------------------------------------------------------------------------------------------
def attr_value(obj, name):
    """An attribute as (dtype, shape, comparable value)."""
    aid = obj.attrs.get_id(name)
    v = obj.attrs[name]
    return aid.dtype, aid.shape, v


def same_values(a, b):
    """Bit for bit for numbers (NaN included), equality for strings and objects."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.names:
        return all(same_values(a[f], b[f]) for f in a.dtype.names)
    if a.dtype.kind == "O":
        return [text(x) for x in a.ravel()] == [text(x) for x in b.ravel()]
    return np.array_equal(a, b, equal_nan=a.dtype.kind in "fc") and a.tobytes() == b.tobytes()


def compare_files(path_a, path_b):
    """Every difference between two results files, except the timing fields."""
    diffs = []
    with h5py.File(path_a, "r") as fa, h5py.File(path_b, "r") as fb:
        def scales(ds):
            return [[s.name for s in ds.dims[i].values()] for i in range(ds.ndim)]

        def compare_attrs(pa, oa, ob, skip):
            na, nb = set(oa.attrs.keys()), set(ob.attrs.keys())
            if na != nb:
                diffs.append(f"{pa}: attributes {sorted(na - nb)} only in A, {sorted(nb - na)} only in B")
            for k in sorted(na & nb):
                if k in skip:
                    continue
                if k in ("DIMENSION_LIST", "REFERENCE_LIST"):
                    continue  # object references: compared by what they point to (below)
                da, sa, va = attr_value(oa, k)
                db, sb, vb = attr_value(ob, k)
                if str(da) != str(db) or sa != sb or not same_values(va, vb):
                    diffs.append(f"{pa} @{k}: A = {va!r} ({da}), B = {vb!r} ({db})")

        def walk(pa, ga, gb):
            na, nb = set(ga.keys()), set(gb.keys())
            if na != nb:
                diffs.append(f"{pa or '/'}: members {sorted(na - nb)} only in A, {sorted(nb - na)} only in B")
            for k in sorted(na & nb):
                p = f"{pa}/{k}"
                oa, ob = ga[k], gb[k]
                if type(oa) is not type(ob):
                    diffs.append(f"{p}: {type(oa).__name__} in A, {type(ob).__name__} in B")
                    continue
                skip = TIMING_CASE_ATTRS if re.fullmatch(r"/cases/[^/]+", p) else set()
                compare_attrs(p, oa, ob, skip)
                if isinstance(oa, h5py.Group):
                    walk(p, oa, ob)
                    continue
                if oa.dtype != ob.dtype or oa.shape != ob.shape:
                    diffs.append(f"{p}: dtype/shape {oa.dtype} {oa.shape} in A, {ob.dtype} {ob.shape} in B")
                    continue
                layout_a = (oa.chunks, oa.compression, oa.compression_opts, oa.shuffle)
                layout_b = (ob.chunks, ob.compression, ob.compression_opts, ob.shuffle)
                if layout_a != layout_b:
                    diffs.append(f"{p}: storage {layout_a} in A, {layout_b} in B")
                if scales(oa) != scales(ob):
                    diffs.append(f"{p}: dimension scales {scales(oa)} in A, {scales(ob)} in B")
                if h5py.h5ds.is_scale(oa.id) != h5py.h5ds.is_scale(ob.id):
                    diffs.append(f"{p}: a dimension scale in only one file")
                va, vb = oa[()], ob[()]
                if p == "/study/summary":
                    for field in oa.dtype.names:
                        if field not in TIMING_SUMMARY_FIELDS and not same_values(va[field], vb[field]):
                            rows = [i for i in range(len(va)) if not same_values(va[field][i:i + 1], vb[field][i:i + 1])]
                            diffs.append(f"{p}[{field}] rows {rows}: A = {va[field][rows]!r}, B = {vb[field][rows]!r}")
                elif not same_values(va, vb):
                    diffs.append(f"{p}: values differ")

        compare_attrs("/", fa, fb, TIMING_ROOT_ATTRS)
        walk("", fa, fb)
    return diffs


class ShardsAndMerge(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.dir = TMP / "shards"
        cls.dir.mkdir()
        cls.a, cls.b = cls.dir / "a.h5", cls.dir / "b.h5"
        cls.run_a = silodyn("run", TINY, "--shard", "1/2", "-o", cls.a, "--progress", "none", "--no-cache")
        cls.run_b = silodyn("run", TINY, "--shard", "2/2", "-o", cls.b, "--progress", "none", "--no-cache")

    def test_shard_files(self):
        # Shard 1/2: indices 0, 2 (granular, empty: all ok); 2/2: 1, 3 (rigid, unsettled: one fails).
        self.assertEqual(self.run_a.returncode, 0, describe(self.run_a))
        self.assertEqual(self.run_b.returncode, 1, describe(self.run_b))
        for path, shard, cases in ((self.a, "1/2", ["empty", "granular"]), (self.b, "2/2", ["rigid", "unsettled"])):
            with h5py.File(path, "r") as f:
                self.assertEqual(text(f.attrs["shard"]), shard)
                self.assertEqual(int(f.attrs["case_count"]), 4)
                self.assertEqual(sorted(f["cases"].keys()), cases)
                self.assertEqual(sorted(text(n) for n in f["study/summary"]["name"]), cases)

    def merge(self, out, *parts):
        if not all(p.is_file() for p in parts):
            self.skipTest("a shard run wrote no file")
        r = silodyn("merge", *parts, "-o", out)
        self.assertEqual(r.returncode, 0, describe(r))
        self.assertTrue(out.is_file())
        self.assertIn("4 cases", r.stdout)
        return out

    def test_merge_equals_single_run(self):
        if not SINGLE.is_file():
            self.skipTest("the tiny study wrote no file")
        merged = self.merge(self.dir / "merged.h5", self.a, self.b)
        diffs = compare_files(SINGLE, merged)
        if diffs:
            self.fail("the merged file (B) differs from the single run's (A) beyond the timing fields:\n  "
                      + "\n  ".join(diffs))

    def test_merge_order_does_not_matter(self):
        ab = self.merge(self.dir / "merged_ab.h5", self.a, self.b)
        ba = self.merge(self.dir / "merged_ba.h5", self.b, self.a)
        diffs = compare_files(ab, ba)
        if diffs:
            self.fail("merge A B differs from merge B A:\n  " + "\n  ".join(diffs))

    def test_merge_missing_shard(self):
        if not self.a.is_file():
            self.skipTest("shard 1/2 wrote no file")
        out = self.dir / "missing.h5"
        r = silodyn("merge", self.a, "-o", out)
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("missing", r.stderr)
        self.assertTrue("2/2" in r.stderr or ("rigid" in r.stderr and "unsettled" in r.stderr),
                        f"the message does not name the missing shard or cases: {r.stderr}")
        self.assertFalse(out.exists(), "a failed merge wrote a file")

    def test_merge_shard_twice(self):
        if not (self.a.is_file() and self.b.is_file()):
            self.skipTest("a shard wrote no file")
        out = self.dir / "twice.h5"
        r = silodyn("merge", self.a, self.a, self.b, "-o", out)
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("1/2", r.stderr)
        self.assertFalse(out.exists(), "a failed merge wrote a file")


# ---------------------------------------------------------------------------------------------
# 4. Killed and interrupted runs
# ---------------------------------------------------------------------------------------------
class Run:
    """silodyn run with --progress json; its stderr lines are read on a thread."""

    def __init__(self, out):
        self.p = subprocess.Popen([str(BIN), "run", str(QUICK), "-o", str(out), "--progress", "json", "--no-cache"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                  text=True, env=ENV, cwd=out.parent)
        self.start = time.monotonic()
        self.events = queue.Queue()
        self.stderr = []
        self.stdout = ""
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()
        # stdout on a thread of its own: communicate() would also read stderr and take the last
        # lines (the ones saying "cancelled") from under _read
        self.out_thread = threading.Thread(target=self._read_stdout, daemon=True)
        self.out_thread.start()

    def _read_stdout(self):
        self.stdout = self.p.stdout.read()

    def _read(self):
        for line in self.p.stderr:
            self.stderr.append(line)
            try:
                self.events.put(json.loads(line))
            except ValueError:
                pass
        self.events.put(None)  # end of stream

    def wait_event(self, pred, until):
        """The first event with pred(event) before monotonic time `until`, else None."""
        while True:
            left = until - time.monotonic()
            if left <= 0:
                return None
            try:
                e = self.events.get(timeout=left)
            except queue.Empty:
                return None
            if e is None:
                self.events.put(None)
                return None
            if pred(e):
                return e

    def finish(self, timeout):
        try:
            self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
            raise
        self.thread.join(5)
        self.out_thread.join(5)
        return self.p.returncode


class Signals(unittest.TestCase):
    def test_sigkill_leaves_no_results_file(self):
        d = TMP / "kill"
        d.mkdir()
        out = d / "k.h5"
        r = Run(out)
        time.sleep(1.0)
        if r.p.poll() is not None:
            r.finish(10)
            self.skipTest(f"the run finished within 1 s (exit {r.p.returncode}): nothing to kill")
        r.p.send_signal(signal.SIGKILL)
        r.finish(10)
        self.assertEqual(r.p.returncode, -signal.SIGKILL)
        self.assertFalse(out.exists(), "a killed run left k.h5")
        self.assertNotIn("k.h5", [p.name for p in d.iterdir()])

    def test_sigkill_while_writing(self):
        # Killed at the end, while (or just before or after) the file is written: k.h5, if there,
        # is whole.
        d = TMP / "kill_late"
        d.mkdir()
        out = d / "k.h5"
        r = Run(out)
        r.wait_event(lambda e: e.get("event") == "case_finished" and e.get("finished") == e.get("total"),
                     time.monotonic() + 60)
        r.p.send_signal(signal.SIGKILL)
        r.finish(10)
        if out.exists():
            with h5py.File(out, "r") as f:
                self.assertEqual(int(f.attrs["case_count"]), 4)
                self.assertEqual(len(f["cases"]), 4)
                self.assertEqual(f["study/summary"].shape, (4,))

    def interrupted_run(self, d, wait_for, sig=signal.SIGINT):
        """Starts the quick study, sends `sig` once `wait_for` says so; returns (Run, exit code)."""
        d.mkdir()
        out = d / "k.h5"
        r = Run(out)
        # The handler is installed before the first event: never signal before that.
        first = r.wait_event(lambda e: True, time.monotonic() + 60)
        self.assertIsNotNone(first, "no progress event from silodyn run:\n" + "".join(r.stderr))
        wait_for(r)
        self.assertIsNone(r.p.poll(), "the run ended before the signal:\n" + "".join(r.stderr))
        r.p.send_signal(sig)
        t_sig = time.monotonic()
        code = r.finish(30)
        return r, code, time.monotonic() - t_sig

    def test_the_same_command_resumes_a_killed_run(self):
        # kill -9 (or out of memory, or a power cut) once some case has finished: the same
        # command runs only the rest, and the file is the one an uninterrupted run writes
        d = TMP / "resume"
        d.mkdir()
        out = d / "k.h5"
        r = Run(out)
        e = r.wait_event(lambda e: e.get("event") == "case_finished", time.monotonic() + 60)
        self.assertIsNotNone(e, "".join(r.stderr))
        r.p.send_signal(signal.SIGKILL)
        r.finish(10)
        if out.exists():
            self.skipTest("the run finished before the kill")
        kept = sorted((d / ".k.h5.cases").glob("*.h5"))
        self.assertGreaterEqual(len(kept), 1, "no checkpoint of the finished case")
        again = silodyn("run", QUICK, "-o", out, "--progress", "json", "--no-cache")
        self.assertEqual(again.returncode, 0, describe(again))
        self.assertIn(f"resuming: {len(kept)} of 4 case(s)", again.stderr)
        started = sum(1 for line in again.stderr.splitlines() if '"case_started"' in line)
        self.assertEqual(started, 4 - len(kept), "finished cases ran again")
        self.assertFalse((d / ".k.h5.cases").exists(), "the checkpoints stay after a whole results file")
        full = d / "full.h5"
        ref = silodyn("run", QUICK, "-o", full, "--progress", "none", "--no-cache")
        self.assertEqual(ref.returncode, 0, describe(ref))
        self.assertEqual(compare_files(full, out), [])
        # --fresh runs every case again
        again = silodyn("run", QUICK, "-o", d / "fresh.h5", "--progress", "none", "--no-cache", "--fresh")
        self.assertEqual(again.returncode, 0, describe(again))
        self.assertNotIn("resuming", again.stderr)

    def test_sighup_and_sigterm_keep_the_finished_cases(self):
        # SIGHUP is what a closed terminal or SSH session sends: it killed the run with every
        # finished case in memory (exit 129, no file). A closed terminal sends it twice (the
        # shell forwards one, the kernel sends one as the session ends): the second must not kill.
        for sig in (signal.SIGHUP, signal.SIGTERM):
            with self.subTest(sig=sig.name):
                d = TMP / f"sig_{sig.name}"
                d.mkdir()
                r = Run(d / "k.h5")
                self.assertIsNotNone(r.wait_event(lambda e: True, time.monotonic() + 60), "".join(r.stderr))
                r.wait_event(lambda e: e.get("event") == "case_finished", r.start + 1.0)
                self.assertIsNone(r.p.poll(), "the run ended before the signal:\n" + "".join(r.stderr))
                r.p.send_signal(sig)
                t_sig = time.monotonic()
                time.sleep(0.001)
                if r.p.poll() is None:
                    r.p.send_signal(sig)
                code = r.finish(30)
                self.assertNotEqual(code, -sig, f"killed by the second {sig.name}")
                self.check_interrupted(r, code, time.monotonic() - t_sig, d / "k.h5")

    def test_a_closed_progress_pipe_does_not_lose_the_results(self):
        # `silodyn run ... 2>&1 | head -2`: the progress pipe closes; SIGPIPE killed the run (141)
        d = TMP / "pipe"
        d.mkdir()
        out = d / "p.h5"
        p = subprocess.Popen([str(BIN), "run", str(TINY), "-o", str(out), "--progress", "json", "--no-cache"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, env=ENV, cwd=d)
        p.stderr.readline()
        p.stderr.close()
        code = p.wait(120)
        self.assertNotEqual(code, -signal.SIGPIPE, "killed by SIGPIPE")
        self.assertEqual(code, 1, "tiny_study has a failing case by design: exit 1")
        with h5py.File(out, "r") as f:
            self.assertEqual(len(f["cases"]), 4)

    def test_sigint_writes_a_whole_file(self):
        def about_one_second(r):
            # ~1 s after the start, or as soon as the first case has finished, whichever is first.
            r.wait_event(lambda e: e.get("event") == "case_finished", r.start + 1.0)

        r, code, took = self.interrupted_run(TMP / "int", about_one_second)
        out = TMP / "int" / "k.h5"
        statuses = self.check_interrupted(r, code, took, out)
        if "cancelled" not in statuses.values():
            # Every case finished before the signal took effect: once more, right at the start.
            r, code, took = self.interrupted_run(TMP / "int_early", lambda r: None)
            statuses = self.check_interrupted(r, code, took, TMP / "int_early" / "k.h5")
        if "cancelled" not in statuses.values():
            self.skipTest(f"every case finished before SIGINT took effect ({statuses}); "
                          "the 'at least one cancelled' check needs a slower study")

    def check_interrupted(self, r, code, took, out):
        err = "".join(r.stderr)
        self.assertLess(took, 10, f"exit {took:.1f} s after SIGINT")
        self.assertTrue(out.is_file(), f"no results file after SIGINT (exit {code})\n{err[-2000:]}")
        with h5py.File(out, "r") as f:
            st = [text(g.attrs["status"]) for g in f["cases"].values()]
        # the finished cases' checkpoints stay while some case was cancelled: the same command
        # resumes (none were written if no case had finished)
        kept = "cancelled" in st and any(x != "cancelled" for x in st)
        self.assertEqual(sorted(p.name for p in out.parent.iterdir()),
                         [".k.h5.cases", "k.h5"] if kept else ["k.h5"], "temporary files left")
        with h5py.File(out, "r") as f:
            self.assertEqual(text(f.attrs["format"]), "silodyn-results")
            self.assertEqual(int(f.attrs["case_count"]), 4)
            self.assertEqual(len(f["cases"]), 4, "every case is in the file")
            summary = f["study/summary"][()]
            self.assertEqual(len(summary), 4)
            statuses = {}
            for name, g in f["cases"].items():
                st = text(g.attrs["status"])
                statuses[name] = st
                self.assertIn(st, ("ok", "cancelled"), f"{name}: {st} {text(g.attrs['error'])}")
                if st == "cancelled":
                    self.assertTrue(text(g.attrs["error"]), f"{name}: a cancelled case says why")
                    self.assertNotIn("metrics", g, f"{name}: a cancelled case has no metrics")
                else:
                    self.assertIn("metrics", g, name)
            self.assertEqual({text(n): text(s) for n, s in zip(summary["name"], summary["status"])}, statuses)
        print(f"[SIGINT: exit {code} {took:.2f} s after the signal; {statuses}]", file=sys.stderr)
        expected = 1 if "cancelled" in statuses.values() else 0
        self.assertEqual(code, expected, f"exit code after SIGINT with statuses {statuses}\n{err[-2000:]}")
        if expected:
            self.assertIn("cancelled", err)
        return statuses


class OutputGuards(unittest.TestCase):
    """What run does about its -o: one writer per file, never over its input, a rescue reported."""

    def test_a_second_run_to_the_same_file_is_refused_while_the_first_runs(self):
        d = TMP / "lock"
        d.mkdir()
        out = d / "k.h5"
        r = Run(out)
        self.assertIsNotNone(r.wait_event(lambda e: True, time.monotonic() + 60), "".join(r.stderr))
        second = silodyn("run", TINY, "-o", out, "--progress", "none", "--no-cache")
        self.assertEqual(second.returncode, 2, describe(second))
        self.assertIn("another silodyn is writing this file", second.stderr)
        self.assertEqual(r.finish(120), 0, "".join(r.stderr))
        with h5py.File(out, "r") as f:
            self.assertEqual(text(f.attrs["study_name"]), "quick-braking", "the first run's results")
        self.assertEqual(sorted(p.name for p in d.iterdir()), ["k.h5"], "the lock file is left")
        # once the first has ended, the file is free again
        again = silodyn("run", TINY, "-o", out, "--progress", "none", "--no-cache")
        self.assertEqual(again.returncode, 1, describe(again))

    def test_the_output_may_not_be_the_input(self):
        d = TMP / "self"
        d.mkdir()
        study = d / "s.json"
        shutil.copy(TINY, study)
        before = study.read_bytes()
        r = silodyn("run", study, "-o", study, "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("is the input file", r.stderr)
        self.assertEqual(study.read_bytes(), before, "the study file was replaced")
        shard = d / "one.h5"
        shutil.copy(SINGLE, shard)
        r = silodyn("merge", shard, "-o", shard)
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("is the input file", r.stderr)
        # a parent that is a file is not "a directory that does not exist"
        r = silodyn("run", study, "-o", study / "x.h5", "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn(f"{study} is not a directory", r.stderr)
        # and merge names the file at fault, not only "shard \"\""
        r = silodyn("merge", shard, "-o", d / "merged.h5")
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn(f"{shard} (shard \"\", study \"tiny\") is not a shard file", r.stderr)

    def test_the_output_estimate_bounds_what_is_written(self):
        # validate's (and the server's budget's) estimate is an upper bound: snapshots cost their
        # object headers and .xmf entries beyond 28 bytes a particle (the estimate said 325 MB
        # where a study wrote 411)
        d = TMP / "estimate"
        d.mkdir()
        study = d / "snap.json"
        study.write_text(json.dumps({
            "name": "snap",
            "base": {"tank": {"shape": "box", "length_m": 1, "width_m": 1, "height_m": 1},
                     "cargo": {"model": "granular", "particles": 100, "material": {"radius_m": 0.05}},
                     "maneuver": {"type": "tank_deceleration", "duration_s": 0.3},
                     "solver": {"settle": {"max_time_s": 10}},
                     "outputs": {"interval_s": 1e-4, "snapshots_interval_s": 0.002}}}))
        v = silodyn("validate", study)
        self.assertEqual(v.returncode, 0, describe(v))
        m = re.search(r"and ([0-9.e+]+) MB of series and snapshots", v.stdout)
        self.assertIsNotNone(m, v.stdout)
        estimate = float(m.group(1)) * 1e6
        r = silodyn("run", study, "-o", d / "snap.h5", "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 0, describe(r))
        written = sum(f.stat().st_size for f in d.iterdir() if f.suffix in (".h5", ".xmf"))
        print(f"[estimate {estimate / 1e6:.3g} MB, written {written / 1e6:.3g} MB]", file=sys.stderr)
        self.assertLessEqual(written, estimate)

    def test_a_pipe_named_as_a_vehicle_or_mesh_file_is_refused_not_waited_on(self):
        d = TMP / "fifo"
        d.mkdir()
        os.mkfifo(d / "v.json")
        os.mkfifo(d / "t.stl")
        for name, base in (("vehicle", {"vehicle": "./v.json", "cargo": {"model": "none"}}),
                           ("mesh", {"tank": {"shape": "mesh", "stl_file": "t.stl"}})):
            with self.subTest(name):
                study = d / f"{name}.json"
                study.write_text(json.dumps({"name": name, "base": base}))
                r = silodyn("validate", study, timeout=20)  # (it blocked until killed)
                self.assertEqual(r.returncode, 2, describe(r))
                self.assertIn("not a regular file", r.stdout + r.stderr)

    def test_a_rescued_results_file_exits_3_and_stale_temporaries_go(self):
        d = TMP / "rescue"
        d.mkdir()
        out = d / "k.h5"
        # a temporary file a killed writer left (a pid that is not running) goes; one of a live
        # process stays
        host = os.uname().nodename
        dead = subprocess.Popen(["true"])
        dead.wait()
        stale = d / f".k.h5.tmp.{host}.{dead.pid}.0"
        live = d / f".k.h5.tmp.{host}.{os.getpid()}.0"
        stale.write_bytes(b"half a file")
        live.write_bytes(b"being written")
        r = Run(out)
        self.assertIsNotNone(r.wait_event(lambda e: True, time.monotonic() + 60), "".join(r.stderr))
        out.mkdir()  # in the way of the rename, as a vanished or full directory would be
        code = r.finish(120)
        err = "".join(r.stderr)
        self.assertEqual(code, 3, f"a rescued file is not where -o said\n{err[-2000:]}")
        m = re.search(r"^results: (.+)$", r.stdout, re.M)
        self.assertIsNotNone(m, r.stdout)
        rescued = Path(m.group(1))
        self.assertNotEqual(rescued, out)
        try:
            with h5py.File(rescued, "r") as f:
                self.assertEqual(len(f["cases"]), 4)
        finally:
            rescued.unlink(missing_ok=True)
        self.assertFalse(stale.exists(), "a dead writer's temporary file is left")
        self.assertTrue(live.exists(), "a live process's temporary file was removed")


# ---------------------------------------------------------------------------------------------
# 5. validate
# ---------------------------------------------------------------------------------------------
class Validate(unittest.TestCase):
    def test_several_problems_at_once(self):
        path = TMP / "three_mistakes.json"
        path.write_text(json.dumps({
            "name": "three-mistakes",
            "base": {"cargo": {"model": "granular", "mass_kg": -5, "colour": "red"},  # out of range; unknown key
                     "maneuver": {"type": "braking", "speed_m_s": "fast"}}}))            # wrong type
        r = silodyn("validate", path)
        self.assertEqual(r.returncode, 2, describe(r))
        for pointer in ("/base/cargo/colour", "/base/cargo/mass_kg", "/base/maneuver/speed_m_s"):
            self.assertIn(pointer, r.stderr, f"{pointer} not reported\n{r.stderr}")

    def test_settings_without_effect_are_notes(self):
        # valid (exit 0), but validate and run say which keys do nothing
        path = TMP / "no_effect.json"
        path.write_text(json.dumps({
            "name": "no-effect",
            "base": {"cargo": {"model": "none", "mass_kg": 3000},
                     "maneuver": {"type": "braking", "speed_m_s": 5}}}))
        r = silodyn("validate", path)
        self.assertEqual(r.returncode, 0, describe(r))
        self.assertIn("note: /base/cargo/mass_kg", r.stdout)
        r = silodyn("run", path, "-o", TMP / "no_effect.h5", "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 0, describe(r))
        self.assertIn("note: /base/cargo/mass_kg", r.stderr)

    def test_shipped_studies(self):
        studies = sorted((SOURCE / "studies").glob("*.json"))
        self.assertIn(QUICK, studies)
        for path in studies:
            with self.subTest(study=path.name):
                r = silodyn("validate", path)
                self.assertEqual(r.returncode, 0, f"{path.name}: {describe(r)}")
                self.assertIn("valid", r.stdout)


    def test_json_text_limits(self):
        # Each of these crashed, or was taken silently, before the shared JSON reader
        # (core's parse_json_text): 100,000 levels overflowed the stack when the value was
        # printed in a problem (SIGSEGV), a key given twice kept the last one, 1e400 was an
        # exception without a file or place, a directory an I/O error without a name.
        cases = {
            "deep.json": ("[" * 100_000 + "]" * 100_000, "nested more than 64 deep"),
            "deep_in_study.json": ('{"name": "x", "description": ' + "[" * 65 + "]" * 65 + "}",
                                   "nested more than 64 deep"),
            "key_twice.json": ('{"name": "a", "base": {"cargo": {"mass_kg": 1, "mass_kg": 2}}}',
                               "/base/cargo/mass_kg: found the key \"mass_kg\" a second time"),
            "key_twice_in_array.json": ('{"name": "a", "sweep": {"cases": [{"name": "p"}, {"name": "q", "name": "r"}]}}',
                                        "/sweep/cases/1/name: found the key"),
            "huge_number.json": ('{"name": "a", "base": {"maneuver": {"speed_m_s": 1e400}}}',
                                 "/base/maneuver/speed_m_s: found not valid JSON"),
        }
        for name, (body, expected) in cases.items():
            with self.subTest(name):
                path = TMP / name
                path.write_text(body)
                r = silodyn("validate", path)
                self.assertEqual(r.returncode, 2, describe(r))
                self.assertIn(name, r.stderr)
                self.assertIn(expected, r.stderr)
        ok = TMP / "depth_64.json"  # 64 levels in all (the study object and 63 arrays) are allowed
        ok.write_text('{"name": "x", "description": ' + "[" * 63 + "]" * 63 + "}")
        r = silodyn("validate", ok)
        self.assertEqual(r.returncode, 2, describe(r))  # description must be a string ...
        self.assertIn("/description", r.stderr)          # ... but the text itself was read
        self.assertNotIn("nested", r.stderr)
        r = silodyn("validate", TMP)
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn(f"{TMP}: 1 problem", r.stderr)
        self.assertIn("the text cannot be read (Is a directory)", r.stderr)

    def test_the_estimate_says_what_a_study_can_cost(self):
        # 5000 spheres at a step of 1e-7 s: the settle alone may take 5e11 particle-steps (hours)
        path = TMP / "tiny_step.json"
        path.write_text(json.dumps({"name": "tiny-step", "base": {
            "tank": {"preset": "box-2"}, "cargo": {"particles": 5000},
            "maneuver": {"type": "braking", "speed_m_s": 10, "max_time_s": 0.01},
            "solver": {"dem_dt_s": 1e-7}, "outputs": {"interval_s": 0.001}}}))
        r = silodyn("validate", path)
        self.assertEqual(r.returncode, 0, describe(r))
        m = re.search(r"estimate: up to ([0-9.e+]+) particle-steps .* and ([0-9.e+]+) MB", r.stdout)
        self.assertIsNotNone(m, describe(r))
        expected = 5000 * (10 + 0.01) / 1e-7  # settle max_time_s 10 s plus the maneuver
        self.assertAlmostEqual(float(m.group(1)) / expected, 1.0, delta=0.01)
        self.assertLess(float(m.group(2)), 1.0)  # 10 rows of series

    def test_particle_count_from_mass_is_capped(self):
        path = TMP / "fine_sand.json"  # 4.7 t of 1 mm spheres: 4.5e8 particles
        path.write_text(json.dumps({"name": "fine-sand", "base": {
            "cargo": {"mass_kg": 4700, "material": {"radius_m": 0.001}}, "solver": {"dem_dt_s": "auto"}}}))
        r = silodyn("validate", path)
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("/base/cargo/mass_kg", r.stderr)
        self.assertIn("at most 2e+07 particles", r.stderr)


# ---------------------------------------------------------------------------------------------
# 6. Exit codes of run
# ---------------------------------------------------------------------------------------------
class RunExitCodes(unittest.TestCase):
    def test_invalid_study(self):
        path = TMP / "invalid_for_run.json"
        path.write_text(json.dumps({"name": "invalid", "base": {"cargo": {"mass_kg": "heavy"}}}))
        out = TMP / "invalid.h5"
        r = silodyn("run", path, "-o", out, "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("/base/cargo/mass_kg", r.stderr)
        self.assertFalse(out.exists(), "an invalid study wrote a results file")
        self.assertEqual([p.name for p in TMP.iterdir() if p.name.startswith("invalid.")], [])

    def test_missing_study(self):
        out = TMP / "missing.h5"
        r = silodyn("run", TMP / "no_such_study.json", "-o", out, "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("no_such_study.json", r.stderr)
        self.assertFalse(out.exists())


    def test_arguments_checked_before_anything_runs(self):
        # Each of these ran the study first (or as another one) before: an --shard the results
        # writer refuses lost the results at the end, one past int's range ran the whole study.
        lane = SOURCE / "studies" / "quick_lane_change.json"
        for shard in ("1/1000000000", "1/4294967297", "0/2", "3/2", "1/2x", "-1/2"):
            with self.subTest(shard=shard):
                out = TMP / "shard_refused.h5"
                t0 = time.monotonic()
                r = silodyn("run", lane, "--shard", shard, "-o", out, "--progress", "none", "--no-cache")
                self.assertEqual(r.returncode, 2, describe(r))
                self.assertIn("--shard", r.stderr)
                self.assertFalse(out.exists())
                self.assertLess(time.monotonic() - t0, 10, "the study ran before --shard was refused")
        a_file = TMP / "not_a_dir"
        a_file.write_text("x")
        r = silodyn("run", lane, "--cache-dir", a_file, "-o", TMP / "cache_refused.h5", "--progress", "none")
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("--cache-dir", r.stderr)
        self.assertEqual(a_file.read_text(), "x")
        # --no-cache silently won over an explicit --cache-dir
        for cmd, plan in (("run", lane), ("convergence", SOURCE / "studies" / "convergence_braking.json")):
            r = silodyn(cmd, plan, "--cache-dir", TMP, "--no-cache", "-o", TMP / "both.h5", "--progress", "none")
            self.assertEqual(r.returncode, 2, describe(r))
            self.assertIn("--no-cache", r.stderr)
            self.assertFalse((TMP / "both.h5").exists())

    def test_output_that_is_not_a_regular_file(self):
        lane = SOURCE / "studies" / "quick_lane_change.json"
        fifo = TMP / "a_fifo"
        os.mkfifo(fifo)
        r = silodyn("run", lane, "-o", fifo, "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("not a regular file", r.stderr)
        self.assertTrue(fifo.is_fifo(), "the pipe was replaced")
        # a symbolic link is followed: its target gets the file, the link stays
        target, link = TMP / "link_target.h5", TMP / "a_link.h5"
        link.symlink_to(target.name)
        r = silodyn("run", lane, "-o", link, "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 0, describe(r))
        self.assertTrue(link.is_symlink(), "the link was replaced by a file")
        self.assertTrue(target.is_file())
        with h5py.File(target, "r") as f:
            self.assertIn("cases", f)


class BenchTruck(unittest.TestCase):
    def test_vehicle_by_name_and_bad_arguments(self):
        r = silodyn("bench", "truck", "--vehicle", "paper_truck", "--repeat", "1")  # by name, as a study names it
        self.assertEqual(r.returncode, 0, describe(r))
        self.assertIn('"bench":"truck"', r.stdout)
        for args, expected in ((["--dt", "nan"], "--dt: found nan"),  # passed CLI11's Range
                               (["--vehicle", str(TMP)], f"{TMP}: not a regular file (a directory, pipe, device or socket)"),  # (an I/O error without a name)
                               (["--vehicle", "no_such_truck"], "no_such_truck.json")):
            with self.subTest(args=args):
                r = silodyn("bench", "truck", *args)
                self.assertEqual(r.returncode, 2, describe(r))
                self.assertIn(expected, r.stderr + r.stdout)


class BenchDem(unittest.TestCase):
    """`silodyn bench dem --length`: the long box for large beds, settled once, then loaded."""

    def bench(self, *args):
        r = silodyn("bench", "dem", *args)
        self.assertEqual(r.returncode, 0, describe(r))
        return json.loads(r.stdout.strip().splitlines()[-1])

    def test_long_box_settles_saves_and_reloads_the_same_bed(self):
        bed = TMP / "bench_long_box.h5"
        args = ("--length", "1.2", "--particles", "150", "--time", "0.02", "--bed", bed)
        first = self.bench(*args)
        self.assertEqual(first["tank"], "box-1-length-1.2")
        self.assertEqual(first["particles"], 150)
        self.assertEqual(first["steps"], 200)
        self.assertFalse(first["bed_loaded"])
        self.assertTrue(bed.is_file())
        self.assertTrue(math.isfinite(first["cog_x_shift_m"]))
        self.assertGreater(first["cog_x_shift_m"], 0.0)  # 0.45 g braking pushes the bed forward
        self.assertGreater(first["bytes_per_particle"], 0.0)
        second = self.bench(*args, "--threads", "2")
        self.assertTrue(second["bed_loaded"])
        self.assertEqual(second["state_hash"], first["state_hash"])  # 1 vs 2 threads, same bits

    def test_contact_precision_defaults_to_float32_for_the_linear_law_and_double_is_asked_for(self):
        bed = TMP / "bench_precision.h5"
        # 400 spheres: a bed in contact (150 in this box lie in one layer and never touch)
        args = ("--length", "1.2", "--particles", "400", "--time", "0.02", "--bed", bed)
        default = self.bench(*args)
        self.assertEqual(default["contact_precision"], "float32")  # auto: the paper's linear law
        self.assertGreater(default["pair_contacts"], 0)
        explicit = self.bench(*args, "--contact-precision", "float32")
        self.assertEqual(explicit["state_hash"], default["state_hash"])
        for name in ("FLOAT32", "Auto"):  # any case, as the help says
            self.assertEqual(self.bench(*args, "--contact-precision", name)["state_hash"], default["state_hash"], name)
        double = self.bench(*args, "--contact-precision", "Double")
        self.assertEqual(double["contact_precision"], "double")
        self.assertTrue(double["bed_loaded"])
        self.assertNotEqual(double["state_hash"], default["state_hash"])  # other arithmetic, other bits
        r = silodyn("bench", "dem", "--contact-precision", "quad")
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("auto,double,float32", r.stderr + r.stdout)

    def test_a_bed_file_of_another_scene_is_kept_unless_replace_bed(self):
        bed = TMP / "bench_other_scene.h5"
        if bed.exists():
            bed.unlink()
        args = ("--length", "1.2", "--time", "0.02", "--bed", bed)
        self.assertFalse(self.bench(*args, "--particles", "150")["bed_loaded"])
        before = bed.read_bytes()
        r = silodyn("bench", "dem", *args, "--particles", "160")
        self.assertEqual(r.returncode, 2, describe(r))
        message = r.stderr + r.stdout
        for part in ("--bed", "another scene", "150 particles", "160 particles", "--replace-bed"):
            self.assertIn(part, message)
        self.assertEqual(bed.read_bytes(), before)  # the other scene's bed is not touched
        replaced = self.bench(*args, "--particles", "160", "--replace-bed")
        self.assertFalse(replaced["bed_loaded"])
        self.assertEqual(replaced["particles"], 160)
        again = self.bench(*args, "--particles", "160")
        self.assertTrue(again["bed_loaded"])
        self.assertEqual(again["state_hash"], replaced["state_hash"])

    def test_length_with_a_paper_tank_is_refused(self):
        r = silodyn("bench", "dem", "--length", "3", "--tank", "box-2")
        self.assertNotEqual(r.returncode, 0, describe(r))
        self.assertIn("--length", r.stderr + r.stdout)
        r = silodyn("bench", "dem", "--length", "-1")
        self.assertNotEqual(r.returncode, 0, describe(r))
        self.assertIn("--length", r.stderr + r.stdout)

    def test_times_and_sizes_must_be_finite(self):
        # --time nan passed CLI11's PositiveNumber and asked for 9e18 steps (a hang)
        for option, value in (("--time", "nan"), ("--time", "1e30"), ("--time", "-1"), ("--time", "inf"),
                              ("--radius", "nan"), ("--length", "nan"), ("--decel-g", "nan"), ("--skin", "nan")):
            with self.subTest(option=option, value=value):
                r = silodyn("bench", "dem", "--particles", "10", option, value, timeout=30)
                self.assertEqual(r.returncode, 2, describe(r))
                self.assertIn(f"{option}: found {value} (allowed: a number in", r.stderr + r.stdout)
                self.assertLess(len(r.stderr + r.stdout), 400, "the message is a page long")



# ---------------------------------------------------------------------------------------------
# Handling outcomes, the recorded definition, the progress stages
# ---------------------------------------------------------------------------------------------
def metrics_of(f, case):
    return {k: float(v[()]) for k, v in f["cases"][case]["metrics"].items()}


class HandlingOutcomes(unittest.TestCase):
    """A step steer or circle that rolls over or spins out says so, and its 'steady' metrics are
    left out; a sweep's vehicle file is recorded by its content (rigid cargo, truck only: < 1 s)."""

    @classmethod
    def setUpClass(cls):
        cls.dir = TMP / "handling"
        cls.dir.mkdir()
        truck = json.loads((SOURCE / "studies" / "vehicles" / "paper_truck.json").read_text())
        truck["road_friction_scale"] = 0.05
        (cls.dir / "truck_ice.json").write_text(json.dumps(truck))
        study = {"name": "handling-outcomes",
                 "base": {"cargo": {"model": "rigid", "rigid_mass_properties": "uniform_fill"}},
                 "sweep": {"cases": [
                     {"name": "step-rollover", "set": {"/maneuver": {"type": "step_steer", "speed_m_s": 25, "steer_rad": 0.3}}},
                     {"name": "step-ok", "set": {"/maneuver": {"type": "step_steer"}}},
                     {"name": "circle-rollover", "set": {"/maneuver": {"type": "steady_circle", "radius_m": 10, "speed_m_s": 20}}},
                     {"name": "circle-ok", "set": {"/maneuver": {"type": "steady_circle", "radius_m": 50, "speed_m_s": 10, "max_time_s": 20}}},
                     {"name": "circle-ice", "set": {"/vehicle": "truck_ice.json",
                                                    "/maneuver": {"type": "steady_circle", "radius_m": 20, "speed_m_s": 15, "max_time_s": 20}}}]}}
        cls.study = cls.dir / "h.json"
        cls.study.write_text(json.dumps(study))
        cls.out = cls.dir / "h.h5"
        cls.proc = silodyn("run", cls.study, "-o", cls.out, "--progress", "none", "--no-cache")

    def test_rollover_and_spin_are_not_steady(self):
        self.assertEqual(self.proc.returncode, 0, describe(self.proc))
        with h5py.File(self.out, "r") as f:
            m = {c: metrics_of(f, c) for c in f["cases"]}
        step = m["step-rollover"]
        self.assertEqual((step["rollover"], step["steady"]), (1.0, 0.0))
        self.assertGreater(abs(step["peak_yaw_rate"]), 0.3)
        for gone in ("steady_yaw_rate", "yaw_rate_rise_time", "yaw_rate_overshoot"):
            self.assertNotIn(gone, step)
        ok = m["step-ok"]
        self.assertEqual((ok["rollover"], ok["steady"]), (0.0, 1.0))
        self.assertGreater(ok["steady_yaw_rate"], 0.0)
        circle = m["circle-rollover"]
        self.assertEqual((circle["rollover"], circle["steady"]), (1.0, 0.0))
        self.assertNotIn("lateral_acceleration", circle)
        held = m["circle-ok"]
        self.assertEqual((held["rollover"], held["steady"]), (0.0, 1.0))
        self.assertAlmostEqual(held["radius"], 50.0, delta=0.5)
        self.assertAlmostEqual(held["lateral_acceleration"], 10.0 ** 2 / 50.0, delta=0.05)
        ice = m["circle-ice"]
        self.assertEqual((ice["rollover"], ice["steady"]), (0.0, 0.0))
        self.assertLess(ice["speed"], 0.9 * 15)
        for gone in ("lateral_acceleration", "yaw_rate", "steer_angle"):
            self.assertNotIn(gone, ice)

    def test_definition_records_a_swept_vehicle_files_content(self):
        self.assertEqual(self.proc.returncode, 0, describe(self.proc))
        with h5py.File(self.out, "r") as f:
            definition = json.loads(text(f["study"]["definition"][()]))
            ice_before = metrics_of(f, "circle-ice")
        vehicle = definition["sweep"]["cases"][4]["set"]["/vehicle"]
        self.assertIsInstance(vehicle, dict)
        self.assertEqual(vehicle["road_friction_scale"], 0.05)
        # rerun from a directory without the vehicle file: the same truck
        elsewhere = TMP / "handling_elsewhere"
        elsewhere.mkdir()
        (elsewhere / "d.json").write_text(json.dumps(definition))
        v = silodyn("validate", elsewhere / "d.json")
        self.assertEqual(v.returncode, 0, describe(v))
        r = silodyn("run", elsewhere / "d.json", "-o", elsewhere / "d.h5", "--progress", "none", "--no-cache")
        self.assertEqual(r.returncode, 0, describe(r))
        with h5py.File(elsewhere / "d.h5", "r") as f:
            self.assertEqual(metrics_of(f, "circle-ice"), ice_before)


class ProgressStages(unittest.TestCase):
    def test_a_granular_case_reports_its_settle_before_its_maneuver(self):
        # one thread: the cases run in order, so `granular` settles the bed `rigid` then takes
        # from memory (with two, whichever asks first settles it)
        r = silodyn("run", TINY, "-o", TMP / "progress.h5", "--progress", "json", "--no-cache", "--threads", "1")
        self.assertEqual(r.returncode, 1, describe(r))  # `unsettled` fails on purpose
        events = [json.loads(line) for line in r.stderr.splitlines() if line.startswith("{")]
        stages = [e["stage"] for e in events if e["event"] == "case_progress" and e["case"] == "granular"]
        self.assertIn("settle", stages, describe(r))
        self.assertIn("maneuver", stages, describe(r))
        self.assertLess(stages.index("settle"), stages.index("maneuver"))
        self.assertEqual(stages.index("maneuver"), len(stages) - stages[::-1].index("settle"))  # no settle after
        settle = [e for e in events if e.get("stage") == "settle"]
        self.assertTrue(all(0 < e["simulated_s"] <= e["end_s"] for e in settle), settle)
        rigid = [e["stage"] for e in events if e["event"] == "case_progress" and e["case"] == "rigid"]
        self.assertNotIn("settle", rigid)


if __name__ == "__main__":
    unittest.main(verbosity=2)
