#!/usr/bin/python3
"""Stiff and extreme cases (issue 7), the CI version of studies/stiff_extreme.json.

Runs tests/data/stiff_extreme_small.json (400 of the paper's spheres in a 1.2 x 0.8 x 0.8 m box,
braking from 10 m/s; fewer particles or shorter runs where a case is expensive) with
`"invalid_cases": "record"`, and checks for every case that it ends as it must: `ok` with every
series and metric finite, or `failed` / `refused` with a message that names the quantity, the
limit and what to change. Then the specific expectations: k = 1e9 N/m at dt = 1e-4 s is refused
naming the limit and "auto", and "auto" runs at half that limit and says so in the components;
zero damping keeps the cargo's kinetic energy bounded; a single sphere runs through its knock on
the front wall; macro steps up to the truck's limit agree with macro step 1; and so on. Every
check fails if the behaviour it names breaks.

Also the CLI for "invalid_cases": "record": `silodyn validate` exits 0 and lists the refused
cases with their problems, the same study with "refuse" is refused (exit 2), `silodyn run` and
`silodyn inspect` exit 1.

Debian's /usr/bin/python3 with h5py and numpy, unittest only. CTest sets SILODYN_BIN and
SILODYN_SOURCE_DIR. About 20-30 s on 2 cores.
"""
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import unittest
from pathlib import Path

import h5py
import numpy as np

sys.dont_write_bytecode = True

if not os.environ.get("SILODYN_BIN"):
    sys.exit("test_stiff_extreme.py: SILODYN_BIN is not set (the silodyn executable; ctest sets it: "
             "ctest --test-dir BUILD -R py_test_stiff_extreme)")
BIN = Path(os.environ["SILODYN_BIN"]).resolve()
SOURCE = Path(os.environ.get("SILODYN_SOURCE_DIR", Path(__file__).resolve().parent.parent))
STUDY = SOURCE / "tests" / "data" / "stiff_extreme_small.json"

# What every case must end as. A change of outcome is a failure (a refusal that became a crash,
# a run that became a stop, or a stop that silently became a result).
EXPECTED = {
    "base": "ok",
    "k-1e4": "failed",               # too soft: the settling bed overlaps by 25 % of a radius
    "k-1e9": "refused",              # dt 1e-4 s above the stability limit 3.6e-6 s
    "k-1e9-auto": "ok",
    "brake-0": "ok",
    "brake-1e6": "ok",
    "speed-0": "ok",
    "speed-40": "ok",
    "mu-0": "ok",
    "mu-1.2": "ok",
    "empty-no-cargo": "ok",
    "empty-granular-0kg": "ok",
    "full-to-roof": "refused",       # solid fraction 0.6, random insertion places 0.38 at most
    "one-particle": "ok",
    "many-small": "refused",         # r = 16.5 mm at dt 1e-4 s: above the limit 7.7e-5 s
    "many-small-auto": "ok",
    "mass-ratio-3": "ok",
    "macro-89": "ok",
    "macro-100": "refused",          # 100 x 1e-4 s above the truck's step limit 8.9e-3 s
    "macro-100-dt5e-5": "ok",
    "damping-0": "ok",
    "damping-overdamped": "refused",  # dashpot limit 6.7e-5 s
    "damping-overdamped-auto": "ok",
    "damping-1e6": "refused",
}
TIMEOUT_S = 300
NUMBER = re.compile(r"\d(\.\d+)?(e[-+]?\d+)?")


def text(v):
    return v.decode() if isinstance(v, bytes) else str(v)


def silodyn(*args, cwd=None):
    return subprocess.run([str(BIN)] + [str(a) for a in args], capture_output=True, text=True,
                          timeout=TIMEOUT_S, cwd=cwd)


def limit_in(message):
    """The stability limit a refusal names, in s."""
    m = re.search(r"above the stability limit ([0-9.e+-]+) s", message)
    return float(m.group(1)) if m else None


class StiffExtreme(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = Path(tempfile.mkdtemp(prefix="silodyn_stiff_extreme_"))
        cls.out = cls.tmp / "small.h5"
        env = dict(os.environ, SILODYN_CACHE_DIR=str(cls.tmp / "cache"))
        cls.run_result = subprocess.run(
            [str(BIN), "run", str(STUDY), "-o", str(cls.out), "--no-cache", "--progress", "none"],
            capture_output=True, text=True, timeout=TIMEOUT_S, env=env)
        cls.f = h5py.File(cls.out, "r") if cls.out.is_file() else None

    @classmethod
    def tearDownClass(cls):
        if cls.f is not None:
            cls.f.close()

    def setUp(self):
        if self.f is None:
            self.fail(f"silodyn run wrote no results file (exit {self.run_result.returncode}):\n"
                      f"{self.run_result.stdout[-3000:]}\n{self.run_result.stderr[-3000:]}")

    # ---- helpers ------------------------------------------------------------------------------
    def case(self, name):
        self.assertIn(name, self.f["cases"], f"case {name} missing from the results")
        return self.f["cases"][name]

    def status(self, name):
        return text(self.case(name).attrs["status"])

    def error(self, name):
        return text(self.case(name).attrs["error"])

    def metric(self, name, m):
        g = self.case(name)
        self.assertIn("metrics", g, f"{name}: no metrics ({self.status(name)}: {self.error(name)})")
        self.assertIn(m, g["metrics"], f"{name}: no metric {m}")
        return float(g["metrics"][m][()])

    def components(self, name):
        return json.loads(text(self.case(name).attrs["components"]))

    def auto_dt(self, name):
        found = [c for c in self.components(name) if c.startswith("dem:auto_dt=")]
        self.assertEqual(len(found), 1, f"{name}: the components do not say which step auto chose: "
                                        f"{self.components(name)}")
        return float(found[0].split("=", 1)[1])

    def series(self, name, path):
        return self.case(name)[path][()]

    # ---- every case ---------------------------------------------------------------------------
    def test_00_run_exit_code_and_every_case_present(self):
        self.assertEqual(self.run_result.returncode, 1,
                         "cases are refused or failed on purpose: exit 1\n" + self.run_result.stderr[-2000:])
        self.assertEqual(sorted(self.f["cases"].keys()), sorted(EXPECTED))
        for name in EXPECTED:
            self.assertIn(name, self.run_result.stdout, "the summary table lists every case")

    def test_01_every_case_ends_as_expected(self):
        got = {name: self.status(name) for name in EXPECTED}
        diff = {n: (EXPECTED[n], got[n], self.error(n)[:300]) for n in EXPECTED if got[n] != EXPECTED[n]}
        self.assertEqual(diff, {}, "expected, found, message")

    def test_02_ok_cases_are_finite_throughout(self):
        for name, want in EXPECTED.items():
            if want != "ok" or self.status(name) != "ok":
                continue
            with self.subTest(name):
                g = self.case(name)
                t = g["time"][()]
                self.assertGreater(len(t), 0, "no time rows")
                self.assertTrue(np.all(np.isfinite(t)))
                self.assertTrue(np.all(np.diff(t) > 0), "time not increasing")
                n_series = 0

                def visit(path, obj):
                    nonlocal n_series
                    if isinstance(obj, h5py.Dataset) and obj.dtype.kind == "f":
                        v = obj[()]
                        self.assertTrue(np.all(np.isfinite(v)), f"{name}/{path} holds NaN or infinity")
                        n_series += 1
                g.visititems(visit)
                self.assertGreater(n_series, 3, "no series")
                self.assertGreater(len(g["metrics"]), 0, "an ok case has metrics")
                self.assertTrue(math.isfinite(float(g.attrs["simulated_time_s"])))

    def test_03_stopped_and_refused_cases_say_what_where_the_limit_and_what_to_change(self):
        for name, want in EXPECTED.items():
            if want == "ok":
                continue
            with self.subTest(name):
                err = self.error(name)
                self.assertTrue(err, "no message")
                self.assertRegex(err, r"\(allowed: .+\)", "no limit / fix part")
                self.assertRegex(err, NUMBER, "no number (the quantity or the limit)")
                self.assertNotRegex(err.lower(), r"\bnan\b")
                g = self.case(name)
                self.assertNotIn("metrics", g, "a case that is not ok has no metrics")
                if want == "refused":
                    # Where: a JSON pointer into the study file; nothing was run.
                    self.assertRegex(err, r"^/(base|sweep)/")
                    self.assertEqual(json.loads(text(g.attrs["components"])), [])
                    self.assertEqual(float(g.attrs["simulated_time_s"]), 0.0)
                    self.assertEqual(len(g["time"][()]), 0)

    # ---- stiffness ----------------------------------------------------------------------------
    def test_10_stiff_contact_refused_at_dt_1e_4_with_the_limit_and_auto(self):
        err = self.error("k-1e9")
        self.assertIn("/base/solver/dem_dt_s", err)
        self.assertIn("found 0.0001 s", err)
        self.assertIn("k_t = 1e+09 N/m", err, "the term that sets the limit, with its numbers")
        self.assertIn('"auto"', err)
        limit = limit_in(err)
        self.assertIsNotNone(limit, err)
        # The criterion of engine/dem/README.md: dt <= 0.1 pi / sqrt(3.5 k_t / m*), m* = m / 2.
        m_star = 0.5 * 2500 * 4 / 3 * math.pi * 0.0448 ** 3
        self.assertAlmostEqual(limit, 0.1 * math.pi / math.sqrt(3.5 * 1e9 / m_star), delta=1e-3 * limit)

    def test_11_auto_picks_half_the_limit_and_says_which(self):
        for auto, refused in (("k-1e9-auto", "k-1e9"), ("many-small-auto", "many-small"),
                              ("damping-overdamped-auto", "damping-overdamped")):
            with self.subTest(auto):
                limit = limit_in(self.error(refused))
                self.assertIsNotNone(limit, self.error(refused))
                dt = self.auto_dt(auto)
                self.assertLess(dt, limit, "auto must pick a stable step")
                self.assertAlmostEqual(dt, 0.5 * limit, delta=2e-3 * limit)
                scene = json.loads(text(self.case(auto).attrs["scene"]))
                self.assertEqual(scene["solver"]["dem_dt_s"], "auto")
        self.assertNotIn("dem:auto_dt", " ".join(self.components("base")), "a fixed step is not called auto")

    def test_12_too_soft_a_contact_stops_while_settling_naming_the_overlap_and_the_fix(self):
        err = self.error("k-1e4")
        for part in ("settling the bed (400 particles", "particle", "overlap", "exceeds the limit 0.25",
                     "raise cargo.material.k_n_N_m (now 1e+04 N/m)"):
            self.assertIn(part, err)
        self.assertNotIn("guards.", err, "the fix is a key of the study file, not of the engine's API")

    # ---- brakes, speeds, friction -------------------------------------------------------------
    def test_20_brake_torques(self):
        self.assertNotIn("stopping_distance", self.case("brake-0")["metrics"], "no brakes, no stop")
        self.assertAlmostEqual(self.metric("brake-0", "distance"), 10.0, delta=0.5)  # 1 s at 10 m/s
        self.assertEqual(self.metric("brake-1e6", "rear_axle_locked"), 1.0)
        self.assertEqual(self.metric("brake-1e6", "front_axle_locked"), 1.0)
        self.assertLess(self.metric("brake-1e6", "rear_lock_onset"), 0.1)
        self.assertLess(self.metric("brake-1e6", "stopping_distance"), self.metric("base", "stopping_distance"))

    def test_21_speeds(self):
        self.assertLessEqual(self.metric("speed-0", "stopping_time"), 1e-3)
        self.assertLess(abs(self.metric("speed-0", "stopping_distance")), 1e-6)
        d40, d10 = self.metric("speed-40", "stopping_distance"), self.metric("base", "stopping_distance")
        self.assertGreater(d40, 10 * d10, "16 x the kinetic energy, less than 16 x the distance (the brake build-up)")
        self.assertLess(d40, 16 * d10)

    def test_22_friction(self):
        # A frictionless bed flows further than a rough one and is still sloshing when the truck stops.
        self.assertGreater(self.metric("mu-0", "cargo_cog_x_shift"), 2 * self.metric("mu-1.2", "cargo_cog_x_shift"))
        ke = self.series("mu-0", "cargo/kinetic_energy")
        self.assertTrue(np.all(np.isfinite(ke)))
        self.assertEqual(self.metric("mu-1.2", "rear_axle_locked"), 0.0)

    # ---- fill ---------------------------------------------------------------------------------
    def test_30_empty_tanks(self):
        self.assertNotIn("cargo", self.case("empty-no-cargo"), "no cargo, no cargo series")
        g = self.case("empty-granular-0kg")
        self.assertEqual(int(g.attrs["particles"]), 0)
        self.assertIn("cargo:granular", self.components("empty-granular-0kg"))
        self.assertTrue(np.all(self.series("empty-granular-0kg", "cargo/wrench") == 0))
        self.assertAlmostEqual(self.metric("empty-granular-0kg", "stopping_distance"),
                               self.metric("empty-no-cargo", "stopping_distance"), delta=0.02)

    def test_31_full_to_the_roof_is_refused_with_the_fill_limit(self):
        err = self.error("full-to-roof")
        self.assertIn("/sweep/cases/12/set/~1cargo/particles", err)
        self.assertIn("solid fraction 0.599", err)
        self.assertIn("up to 0.38", err)

    def test_32_a_single_sphere_runs_through_its_knock(self):
        self.assertEqual(int(self.case("one-particle").attrs["particles"]), 1)
        self.assertGreater(self.metric("one-particle", "cargo_cog_x_shift"), 0.3, "it rolls to the front wall")
        w = self.series("one-particle", "cargo/wrench")
        weight = 2500 * 4 / 3 * math.pi * 0.0448 ** 3 * 9.80665
        self.assertGreater(np.linalg.norm(w[:, :3], axis=1).max(), 5 * weight, "the knock on the wall")
        # At rest at the start: the settled sphere rests on the floor (it used to start mid-bounce).
        self.assertAlmostEqual(-w[0, 2], weight, delta=0.2 * weight)

    def test_33_small_particles_refused_at_dt_1e_4_run_with_auto(self):
        err = self.error("many-small")
        self.assertIn("above the stability limit 7.695e-05 s", err)
        self.assertEqual(int(self.case("many-small-auto").attrs["particles"]), 400)

    # ---- mass ratio, macro steps --------------------------------------------------------------
    def test_40_mass_ratio_3(self):
        g = self.case("mass-ratio-3")
        scene = json.loads(text(g.attrs["scene"]))
        mass = scene["cargo"]["particles"] * scene["cargo"]["material"]["density_kg_m3"] * 4 / 3 * math.pi * 0.11 ** 3
        self.assertGreater(mass / 10310, 2.8, "a cargo of about 3 x the truck's mass")
        self.assertGreater(self.metric("mass-ratio-3", "stopping_distance"), self.metric("base", "stopping_distance"))
        energy_scale = mass * (0.5 * 10 ** 2 + 9.80665 * 1.5)
        self.assertLess(abs(self.metric("mass-ratio-3", "coupling_energy_residual")), 0.01 * energy_scale)

    def test_41_macro_steps_up_to_the_truck_limit_agree_with_one(self):
        err = self.error("macro-100")
        self.assertIn("/sweep/cases/18/set/~1solver~1macro_steps", err)
        self.assertIn("macro_steps <= 89 at dem_dt_s 0.0001 s", err)
        d1 = self.metric("base", "stopping_distance")
        for name, n in (("macro-89", 89), ("macro-100-dt5e-5", 100)):
            with self.subTest(name):
                self.assertIn(f"macro_steps={n}", " ".join(self.components(name)))
                self.assertAlmostEqual(self.metric(name, "stopping_distance"), d1, delta=0.01 * d1)
                self.assertAlmostEqual(self.metric(name, "cargo_cog_x_shift"),
                                       self.metric("base", "cargo_cog_x_shift"), delta=0.02)

    # ---- damping ------------------------------------------------------------------------------
    def test_50_zero_damping_keeps_the_kinetic_energy_bounded(self):
        ke0, ke = self.series("base", "cargo/kinetic_energy"), self.series("damping-0", "cargo/kinetic_energy")
        self.assertTrue(np.all(np.isfinite(ke)))
        # No more than the damped bed (the paper's damping is light: restitution about 0.99) ...
        self.assertLess(ke.max(), 2 * ke0.max())
        # ... and no growth once the truck has stopped: the undamped bed keeps ringing, bounded.
        tail = ke[int(0.8 * len(ke)):]
        self.assertLess(tail.max(), 0.25 * ke.max())
        # Bounded by the work the braking can do on the bed's motion relative to the tank.
        scene = json.loads(text(self.case("damping-0").attrs["scene"]))
        mass = 400 * 2500 * 4 / 3 * math.pi * 0.0448 ** 3
        decel = -self.series("damping-0", "vehicle/acceleration")[:, 0].min()
        self.assertLess(ke.max(), mass * decel * scene["tank"]["length_m"])
        self.assertEqual(scene["cargo"]["material"]["c_n_Ns_m"], 0)

    def test_51_overdamped_contacts(self):
        err = self.error("damping-overdamped")
        self.assertIn("tangential dashpot", err)
        self.assertIn('"auto"', err)
        self.assertIn("c_t = 1000 N s/m", err)
        # Overdamped (damping ratio about 2): no bounce, the bed flows like the paper's.
        self.assertAlmostEqual(self.metric("damping-overdamped-auto", "stopping_distance"),
                               self.metric("base", "stopping_distance"), delta=0.01 * self.metric("base", "stopping_distance"))
        self.assertLess(self.metric("damping-overdamped-auto", "max_overlap_fraction"),
                        self.metric("damping-0", "max_overlap_fraction"))
        self.assertIn("dashpot", self.error("damping-1e6"))

    # ---- the CLI for invalid_cases -----------------------------------------------------------
    def test_60_validate_lists_the_refused_cases_and_exits_0(self):
        r = silodyn("validate", STUDY)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        refused = [n for n, s in EXPECTED.items() if s == "refused"]
        self.assertIn(f"valid, {len(EXPECTED)} case(s), {len(refused)} would be refused", r.stdout)
        for name in refused:
            self.assertRegex(r.stdout, rf"\n  {re.escape(name)}: refused\n      /(base|sweep)/", name)
        for name in EXPECTED:
            if EXPECTED[name] != "refused":
                self.assertNotIn(f"  {name}: refused", r.stdout)
        # The same study with the default "refuse" is refused as a whole, every problem listed.
        d = json.loads(STUDY.read_text())
        del d["invalid_cases"]
        p = self.tmp / "refuse.json"
        p.write_text(json.dumps(d))
        r = silodyn("validate", p)
        self.assertEqual(r.returncode, 2, r.stdout + r.stderr)
        self.assertIn("/sweep/cases/18/set/~1solver~1macro_steps", r.stderr)
        r = silodyn("run", p, "-o", self.tmp / "refuse.h5", "--no-cache", "--progress", "none")
        self.assertEqual(r.returncode, 2)
        self.assertFalse((self.tmp / "refuse.h5").exists())

    def test_61_inspect_shows_refused_and_exits_1(self):
        r = silodyn("inspect", self.out)
        self.assertEqual(r.returncode, 1, r.stdout + r.stderr)
        self.assertRegex(r.stdout, r"\nmacro-100 +refused ")
        r = silodyn("inspect", "--json", self.out)
        summary = json.loads(r.stdout)
        status = {c["name"]: c["status"] for c in summary["cases"]}
        self.assertEqual(status, {n: self.status(n) for n in EXPECTED})
        rows = self.f["study/summary"][()]
        self.assertEqual({text(r["name"]): text(r["status"]) for r in rows}, status)


if __name__ == "__main__":
    unittest.main(verbosity=2)
