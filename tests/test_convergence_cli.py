#!/usr/bin/python3
"""`silodyn convergence` end to end: a small plan (tests/data/tiny_convergence.json, a few
seconds) run through the CLI; the results file's /convergence group read back with h5py; the
Markdown table; the work-precision plot; a refused plan. CTest sets SILODYN_BIN and
SILODYN_SOURCE_DIR.
"""
import math
import os
import subprocess
import sys
import tempfile
import unittest
from pathlib import Path

import h5py

sys.dont_write_bytecode = True
BIN = Path(os.environ.get("SILODYN_BIN", ""))
if not BIN.is_file():
    sys.exit("test_convergence_cli.py: SILODYN_BIN is not set to the silodyn executable")
SOURCE = Path(os.environ.get("SILODYN_SOURCE_DIR", Path(__file__).resolve().parent.parent))
PLAN = SOURCE / "tests" / "data" / "tiny_convergence.json"
RUNGS = ["reference", "seed-2", "seed-3", "dem_dt-5e-05", "dem_dt-0.0001", "macro_steps-4", "macro_steps-16"]


class Convergence(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="silodyn-conv-")
        cls.dir = Path(cls.tmp.name)
        cls.out = cls.dir / "conv.h5"
        env = dict(os.environ, SILODYN_CACHE_DIR=str(cls.dir / "cache"))
        cls.proc = subprocess.run([str(BIN), "convergence", str(PLAN), "-o", str(cls.out), "--progress", "none",
                                  "--no-cache"], capture_output=True, text=True, timeout=300, env=env)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_runs_and_prints_the_table(self):
        self.assertEqual(self.proc.returncode, 0, self.proc.stderr)
        md = (self.dir / "conv.md").read_text()
        self.assertEqual(md.strip(), self.proc.stdout.split("\nresults:")[0].strip())
        for r in RUNGS:
            self.assertIn(f"| {r} |", md)
        self.assertIn("seed spread", md)

    def test_one_group_per_rung_with_errors_and_cost(self):
        with h5py.File(self.out, "r") as f:
            conv = f["convergence"]
            self.assertEqual(sorted(conv.keys()), sorted(RUNGS))
            self.assertEqual(int(conv.attrs["seeds"]), 2)
            self.assertGreaterEqual(float(conv.attrs["seed_std.stopping_distance"]), 0.0)
            ref = conv["reference"]
            self.assertEqual(ref.attrs["status"], "ok")
            d = conv["dem_dt-0.0001"]
            self.assertEqual(d.attrs["ladder"], "dem_dt")
            self.assertAlmostEqual(float(d.attrs["numeric_value"]), 1e-4)
            self.assertGreater(float(d.attrs["wall_time_s"]), 0.0)
            self.assertGreater(float(d.attrs["particle_steps_per_s"]), 0.0)
            # the cost: the maneuver loop alone, as the case records it; the reference's settled
            # its bed (the case's wall time counts that, the run time does not)
            for name in ("reference", "dem_dt-0.0001"):
                g = conv[name]
                self.assertEqual(float(g.attrs["run_time_s"]),
                                 float(f[f"cases/{name}"].attrs["maneuver_wall_time_s"]), name)
                self.assertGreater(float(g.attrs["run_time_s"]), 0.0, name)
                self.assertLess(float(g.attrs["run_time_s"]), float(g.attrs["wall_time_s"]), name)
            # The error attributes agree with the metrics of the cases in the same file.
            ref_sd = float(f["cases/reference/metrics/stopping_distance"][()])
            sd = float(f["cases/dem_dt-0.0001/metrics/stopping_distance"][()])
            self.assertAlmostEqual(float(d.attrs["error.stopping_distance"]), sd - ref_sd, places=12)
            self.assertTrue(math.isfinite(float(d.attrs["order.stopping_distance"])) or sd == ref_sd)
            self.assertGreater(float(conv["macro_steps-16"].attrs["rel_rms.wheels.Fz.RL"]), 0.0)

    def test_work_precision_plot(self):
        r = subprocess.run(["/usr/bin/python3", str(SOURCE / "studies" / "plot.py"), str(self.out), "--no-per-case",
                            "-o", str(self.dir / "plots")], capture_output=True, text=True, timeout=300)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertGreater((self.dir / "plots" / "work_precision.png").stat().st_size, 10000)

    def test_work_precision_data_band_and_zero_errors(self):
        sys.path.insert(0, str(SOURCE / "studies"))
        import plot
        with h5py.File(self.out, "r") as f:
            data = plot.work_precision_data(f)
            conv = f["convergence"]
            q = data["quantities"]["rel_error.stopping_distance"]
            ref = float(conv["reference"].attrs["value.stopping_distance"])
            std = float(conv.attrs["seed_std.stopping_distance"])
            # the same band the table marks with "~": 2 sqrt(2) seed standard deviations
            self.assertGreater(std, 0.0, "the seeds of this plan differ")
            self.assertAlmostEqual(q["band"], 2 * math.sqrt(2) * std / abs(ref), places=14)
            n = sum(len(l["points"]) + len(l["zeros"]) for l in q["ladders"].values())
            self.assertEqual(n, sum(1 for r in RUNGS if r.startswith(("dem_dt", "macro_steps"))))
        # a rung whose error is exactly 0 is kept (drawn on the bottom edge), not dropped
        copy = self.dir / "zero.h5"
        copy.write_bytes(self.out.read_bytes())
        with h5py.File(copy, "r+") as f:
            f["convergence/macro_steps-4"].attrs["rel_error.stopping_distance"] = 0.0
        with h5py.File(copy, "r") as f:
            lad = plot.work_precision_data(f)["quantities"]["rel_error.stopping_distance"]["ladders"]["macro_steps"]
            self.assertEqual([z[1] for z in lad["zeros"]], ["macro_steps-4"])
            self.assertNotIn("macro_steps-4", [p[2] for p in lad["points"]])
        r = subprocess.run(["/usr/bin/python3", str(SOURCE / "studies" / "plot.py"), str(copy), "--no-per-case",
                            "-o", str(self.dir / "zplots")], capture_output=True, text=True, timeout=300)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertTrue((self.dir / "zplots" / "work_precision.png").is_file())

    def test_a_bad_plan_is_refused_with_the_pointer(self):
        bad = self.dir / "bad.json"
        bad.write_text('{"name": "b", "ladders": [{"name": "dem_dt", "path": "/solver/dem_dt_s", "values": [1e-4]}], "x": 1}')
        r = subprocess.run([str(BIN), "convergence", str(bad), "-o", str(self.dir / "b.h5")], capture_output=True,
                           text=True, timeout=60)
        self.assertEqual(r.returncode, 2)
        self.assertIn("/ladders/0/values", r.stderr)
        self.assertIn("/x", r.stderr)
        self.assertFalse((self.dir / "b.h5").exists())

    def test_the_table_may_not_replace_the_results(self):
        # -o X.md made the table's default path the results' own: the table overwrote them
        for args in (["-o", str(self.dir / "same.md")],
                     ["-o", str(self.dir / "same.h5"), "--markdown", str(self.dir / "same.h5")]):
            with self.subTest(args=args):
                r = subprocess.run([str(BIN), "convergence", str(PLAN), *args, "--progress", "none", "--no-cache"],
                                   capture_output=True, text=True, timeout=60)
                self.assertEqual(r.returncode, 2, r.stderr)
                self.assertIn("is the file -o names", r.stderr)
                self.assertFalse(Path(args[1]).exists(), "the plan ran")
        r = subprocess.run([str(BIN), "convergence", str(PLAN), "-o", str(self.dir / "t.h5"), "--markdown",
                            "/nonexistent-dir/x.md", "--no-cache"], capture_output=True, text=True, timeout=60)
        self.assertEqual(r.returncode, 2, r.stderr)
        self.assertIn("--markdown /nonexistent-dir/x.md", r.stderr)


if __name__ == "__main__":
    unittest.main(verbosity=2)
