#!/usr/bin/python3
"""The cluster fan-out scripts end to end, run locally: deploy/cluster/run-shard.sh once per shard
index (as a Slurm array task would, and as a Kubernetes Indexed Job pod would), then
deploy/cluster/merge-shards.sh; the merged file must equal a single `silodyn run` of the same
study in every dataset and attribute except the timing fields. Also: what the scripts refuse
(no index variable, an index out of range, a missing shard).

Runs with Debian's /usr/bin/python3 (h5py, numpy), unittest only:
  SILODYN_BIN=BUILD/bin/silodyn SILODYN_SOURCE_DIR=REPO /usr/bin/python3 tests/integration/test_cluster_shards.py
The study is tests/data/tiny_study.json (four small cases, one of which fails on purpose); the
SIGTERM test interrupts studies/quick_braking.json. Every run writes into a temporary directory
with its own empty bed cache. About 15-20 s on 2 cores.
"""
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import unittest
from pathlib import Path

import h5py

sys.dont_write_bytecode = True

if not os.environ.get("SILODYN_BIN"):
    sys.exit("test_cluster_shards.py: SILODYN_BIN is not set (the silodyn executable)")
BIN = Path(os.environ["SILODYN_BIN"]).resolve()
if not (BIN.is_file() and os.access(BIN, os.X_OK)):
    sys.exit(f"test_cluster_shards.py: SILODYN_BIN={BIN} is not an executable file")
SOURCE = Path(os.environ.get("SILODYN_SOURCE_DIR", Path(__file__).resolve().parents[2])).resolve()
TINY = SOURCE / "tests" / "data" / "tiny_study.json"
QUICK = SOURCE / "studies" / "quick_braking.json"  # a few seconds per granular case: time to interrupt
RUN_SHARD = SOURCE / "deploy" / "cluster" / "run-shard.sh"
MERGE_SHARDS = SOURCE / "deploy" / "cluster" / "merge-shards.sh"
STEM = "tiny_study"  # shard files are named after the study file
CASES = ["granular", "rigid", "empty", "unsettled"]  # tiny_study.json, in case order; unsettled fails

# schemas/results.md: the fields that measure the run rather than the physics.
# Variables the scripts read: none may leak in from the environment the tests run in (a CI job
# that itself runs inside a Slurm allocation, say).
SHARD_VARS = ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "SLURM_CPUS_PER_TASK", "JOB_COMPLETION_INDEX",
              "SHARD_INDEX", "SHARD_COUNT", "SILODYN_THREADS")

TMP = None
SINGLE = None  # the tiny study run once, whole
SINGLE_RUN = None


def base_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in SHARD_VARS}
    env["SILODYN_BIN"] = str(BIN)
    env["SILODYN_CACHE_DIR"] = tempfile.mkdtemp(prefix="cache_", dir=TMP)  # a fresh, empty bed cache
    env.update({k: str(v) for k, v in extra.items()})
    return env


def run(cmd, env, timeout=120):
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=TMP, stdin=subprocess.DEVNULL)


def describe(r):
    return f"exit {r.returncode}\n--- stdout\n{r.stdout[-3000:]}\n--- stderr\n{r.stderr[-3000:]}"


def text(v):
    return v.decode() if isinstance(v, bytes) else str(v)


def setUpModule():
    global TMP, SINGLE, SINGLE_RUN
    TMP = Path(tempfile.mkdtemp(prefix="silodyn_cluster_test_"))
    SINGLE = TMP / "single.h5"
    t0 = time.monotonic()
    SINGLE_RUN = run([BIN, "run", TINY, "-o", SINGLE, "--progress", "none", "--no-cache"], base_env())
    print(f"[single run: {time.monotonic() - t0:.2f} s]", file=sys.stderr)


def tearDownModule():
    if TMP is not None:
        shutil.rmtree(TMP, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# File comparison (as tests/test_study_cli.py): everything except the timing fields.
# ---------------------------------------------------------------------------------------------
# One comparison for every test that checks "equal except timing": tests/test_study_cli.py's.
sys.path.insert(0, str(SOURCE / "tests"))
from test_study_cli import compare_files  # noqa: E402


# ---------------------------------------------------------------------------------------------
# Fan-out and merge, as a scheduler would run them
# ---------------------------------------------------------------------------------------------
class FanOutAndMerge(unittest.TestCase):
    def check_single(self):
        if not SINGLE.is_file():
            self.skipTest(f"the single run wrote no file: {describe(SINGLE_RUN)}")
        self.assertEqual(SINGLE_RUN.returncode, 1, "one case fails on purpose: exit 1\n" + describe(SINGLE_RUN))

    def check_shards(self, outdir, count, runs):
        """Each task exited 0 (a failed case is a result, recorded in its shard) and wrote its file."""
        for i, r in enumerate(runs, start=1):
            self.assertEqual(r.returncode, 0, f"shard {i}/{count}: {describe(r)}")
            self.assertIn(f"shard {i} of {count}", r.stderr)
            self.assertIn('"event"', r.stderr, "--progress json: progress events on stderr")
            path = outdir / f"{STEM}.shard-{i}-of-{count}.h5"
            self.assertTrue(path.is_file(), f"no {path.name}: {describe(r)}")
            mine = [c for k, c in enumerate(CASES) if k % count == i - 1]
            with h5py.File(path, "r") as f:
                self.assertEqual(text(f.attrs["shard"]), f"{i}/{count}")
                self.assertEqual(sorted(f["cases"].keys()), sorted(mine))
            if "unsettled" in mine:
                self.assertIn("1 case(s) failed", r.stderr, describe(r))
        self.assertEqual(sorted(p.name for p in outdir.iterdir()),
                         sorted(f"{STEM}.shard-{i}-of-{count}.h5" for i in range(1, count + 1)),
                         "only the shard files in OUTDIR")

    def merge_and_compare(self, outdir, count):
        merged = TMP / f"merged-{outdir.name}.h5"
        r = run([MERGE_SHARDS, outdir, count, merged], base_env())
        # As a single run of the tiny study: exit 1, one case failed; the summary table on stdout.
        self.assertEqual(r.returncode, 1, describe(r))
        self.assertTrue(merged.is_file(), describe(r))
        self.assertIn("unsettled", r.stdout)
        self.assertIn("failed", r.stdout)
        with h5py.File(merged, "r") as f:
            self.assertNotIn("shard", f.attrs, "a merged file is a whole-study file")
            self.assertEqual(int(f.attrs["case_count"]), len(CASES))
        diffs = compare_files(SINGLE, merged)
        if diffs:
            self.fail(f"the merged file (B, {count} shards) differs from the single run's (A) beyond the "
                      "timing fields:\n  " + "\n  ".join(diffs))

    def test_slurm_array_style(self):
        # sbatch --array=1-2 --cpus-per-task=1: SLURM_ARRAY_TASK_ID 1..2, the count from
        # SLURM_ARRAY_TASK_COUNT, --threads from SLURM_CPUS_PER_TASK, and an extra option after --.
        self.check_single()
        outdir = TMP / "slurm"
        count = 2
        runs = []
        for task in range(1, count + 1):
            env = base_env(SLURM_ARRAY_TASK_ID=task, SLURM_ARRAY_TASK_COUNT=count, SLURM_CPUS_PER_TASK=1)
            runs.append(run([RUN_SHARD, TINY, outdir, "--", "--no-cache"], env))
            self.assertEqual(os.listdir(env["SILODYN_CACHE_DIR"]), [], "the option after -- (--no-cache) was not passed")
            self.assertIn("index from SLURM_ARRAY_TASK_ID, count from SLURM_ARRAY_TASK_COUNT", runs[-1].stderr)
        self.check_shards(outdir, count, runs)
        self.merge_and_compare(outdir, count)

    def test_kubernetes_indexed_job_style(self):
        # completionMode: Indexed, completions 3: JOB_COMPLETION_INDEX 0..2 (0-based), the count
        # from SHARD_COUNT (the Job manifest sets it), each pod with its own bed cache.
        self.check_single()
        outdir = TMP / "k8s"
        count = 3
        runs = []
        for index in range(count):
            env = base_env(JOB_COMPLETION_INDEX=index, SHARD_COUNT=count)
            runs.append(run([RUN_SHARD, TINY, outdir], env))
            self.assertIn("index from JOB_COMPLETION_INDEX, count from SHARD_COUNT", runs[-1].stderr)
            self.assertIn(f"{STEM}.shard-{index + 1}-of-{count}.h5", runs[-1].stderr)
        self.check_shards(outdir, count, runs)
        self.merge_and_compare(outdir, count)

        # A shard missing: merge-shards.sh names it, merges nothing.
        partial = TMP / "k8s-partial"
        partial.mkdir()
        for i in (1, 3):
            shutil.copy(outdir / f"{STEM}.shard-{i}-of-{count}.h5", partial)
        out = TMP / "partial.h5"
        r = run([MERGE_SHARDS, partial, count, out], base_env())
        self.assertNotEqual(r.returncode, 0, describe(r))
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn(f"{STEM}.shard-2-of-{count}.h5", r.stderr)
        self.assertNotIn(f"{STEM}.shard-1-of-{count}.h5", r.stderr, "only the missing shard is listed")
        self.assertFalse(out.exists(), "a refused merge wrote a file")

        # Two studies' shards in one directory: refused unless the STUDY argument names one.
        two = TMP / "k8s-two-studies"
        two.mkdir()
        for i in range(1, count + 1):
            shutil.copy(outdir / f"{STEM}.shard-{i}-of-{count}.h5", two)
        shutil.copy(outdir / f"{STEM}.shard-1-of-{count}.h5", two / f"other.shard-1-of-{count}.h5")
        r = run([MERGE_SHARDS, two, count, out], base_env())
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("several studies", r.stderr)
        self.assertIn("other", r.stderr)
        self.assertFalse(out.exists())
        r = run([MERGE_SHARDS, two, count, out, f"{STEM}.json"], base_env())
        self.assertEqual(r.returncode, 1, describe(r))
        self.assertEqual(compare_files(SINGLE, out), [])
        out.unlink()

        # The wrong count: every file is missing (none is named *-of-2), and all are listed.
        r = run([MERGE_SHARDS, outdir, 2, out], base_env())
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("missing", r.stderr)
        self.assertFalse(out.exists())


class Interrupted(unittest.TestCase):
    def test_sigterm_cancels_and_exits_1(self):
        # A scheduler's SIGTERM (time limit, preemption, pod deletion) reaches silodyn through the
        # script; the shard file is still written, with cancelled cases, and the task exits 1 so
        # that it is rerun rather than merged.
        outdir = TMP / "interrupted"
        p = subprocess.Popen([str(RUN_SHARD), str(QUICK), str(outdir)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, cwd=TMP,
                             env=base_env(SHARD_INDEX=1, SHARD_COUNT=2))
        lines = []
        try:
            for line in p.stderr:  # silodyn's first progress event: its signal handler is in place
                lines.append(line)
                if '"event"' in line:
                    break
            time.sleep(0.5)
            p.send_signal(signal.SIGTERM)
            t_sig = time.monotonic()
            out, err = p.communicate(timeout=30)
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate()
        err = "".join(lines) + err
        took = time.monotonic() - t_sig
        path = outdir / "quick_braking.shard-1-of-2.h5"
        if p.returncode == 0 and "interrupted" not in err:
            self.skipTest("every case finished before SIGTERM took effect")
        self.assertEqual(p.returncode, 1, f"exit {p.returncode}\n{err[-2000:]}")
        self.assertTrue(path.is_file(), f"no shard file after SIGTERM\n{err[-2000:]}")
        with h5py.File(path, "r") as f:
            statuses = {name: text(g.attrs["status"]) for name, g in f["cases"].items()}
        self.assertIn("cancelled", statuses.values(), statuses)
        self.assertIn("interrupted", err)
        self.assertIn("rerun this index", err)
        self.assertLess(took, 15, f"exit {took:.1f} s after SIGTERM")


# ---------------------------------------------------------------------------------------------
# What run-shard.sh refuses (nothing is simulated)
# ---------------------------------------------------------------------------------------------
class Refusals(unittest.TestCase):
    def refused(self, env, *args):
        outdir = Path(tempfile.mkdtemp(prefix="refused_", dir=TMP)) / "out"
        r = run([RUN_SHARD, TINY, outdir, *args], env)
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertFalse(outdir.exists() and any(outdir.iterdir()), "a refused shard wrote something")
        return r.stderr

    def test_no_index_variable(self):
        err = self.refused(base_env(), 4)
        self.assertIn("no shard index", err)
        for var in ("SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX", "SHARD_INDEX"):
            self.assertIn(var, err)

    def test_no_count(self):
        err = self.refused(base_env(SHARD_INDEX=1))
        self.assertIn("no shard count", err)
        self.assertIn("SHARD_COUNT", err)
        self.assertIn("SLURM_ARRAY_TASK_COUNT", err)

    def test_index_out_of_range(self):
        # 0-based: 3 is the fourth shard of 3.
        err = self.refused(base_env(JOB_COMPLETION_INDEX=3, SHARD_COUNT=3))
        self.assertIn("out of range", err)
        self.assertIn("JOB_COMPLETION_INDEX=3", err)
        # 1-based: an array submitted as --array=0-3.
        err = self.refused(base_env(SLURM_ARRAY_TASK_ID=0, SLURM_ARRAY_TASK_COUNT=4))
        self.assertIn("SLURM_ARRAY_TASK_ID=0", err)
        self.assertIn("--array=1-4", err)
        # A one-task rerun (sbatch --array=3) without the COUNT argument: count 1, index 3.
        err = self.refused(base_env(SLURM_ARRAY_TASK_ID=3, SLURM_ARRAY_TASK_COUNT=1))
        self.assertIn("SLURM_ARRAY_TASK_ID=3", err)
        err = self.refused(base_env(SHARD_INDEX=5), 4)
        self.assertIn("SHARD_INDEX=5", err)
        self.assertIn("the COUNT argument", err)

    def test_not_a_number(self):
        err = self.refused(base_env(SHARD_INDEX="two", SHARD_COUNT=4))
        self.assertIn("SHARD_INDEX", err)
        err = self.refused(base_env(SHARD_INDEX=1), "many")
        self.assertIn("COUNT", err)

    def test_numbers_past_nine_digits(self):
        # bash arithmetic wrapped 2^64 + 1 to 1: this ran as shard 1 of 2
        err = self.refused(base_env(SHARD_INDEX="18446744073709551617"), "18446744073709551618")
        self.assertIn("at most 9 digits", err)
        err = self.refused(base_env(SHARD_INDEX=1, SHARD_COUNT="99999999999999999999"))
        self.assertIn("at most 9 digits", err)

    def test_a_refused_rerun_keeps_the_shard_an_earlier_run_wrote(self):
        # run-shard.sh removed the shard file before silodyn had read its options
        outdir = TMP / "rerun"
        env = base_env(SHARD_INDEX=2, SHARD_COUNT=2)
        first = run([RUN_SHARD, TINY, outdir], env)
        path = outdir / f"{STEM}.shard-2-of-2.h5"
        self.assertIn(first.returncode, (0, 1), describe(first))
        self.assertTrue(path.is_file(), describe(first))
        data = path.read_bytes()
        for what, e, extra in (("an unknown option", env, ["--", "--thread", "2"]),
                               ("bad threads", base_env(SHARD_INDEX=2, SHARD_COUNT=2, SILODYN_THREADS="abc"), [])):
            with self.subTest(what):
                r = run([RUN_SHARD, TINY, outdir, *extra], e)
                self.assertEqual(r.returncode, 2, describe(r))
                self.assertEqual(path.read_bytes(), data, "the earlier shard file was removed or changed")

    def test_slurm_first(self):
        # SLURM_ARRAY_TASK_ID is read before JOB_COMPLETION_INDEX and SHARD_INDEX.
        err = self.refused(base_env(SLURM_ARRAY_TASK_ID=7, JOB_COMPLETION_INDEX=0, SHARD_INDEX=1), 2)
        self.assertIn("SLURM_ARRAY_TASK_ID=7", err)


if __name__ == "__main__":
    unittest.main(verbosity=2)
