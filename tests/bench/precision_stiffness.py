#!/usr/bin/python3
"""float32 against double contacts by contact stiffness, on a bed at rest.

Usage: tests/bench/precision_stiffness.py [OUT.h5]
Runs tests/bench/precision_stiffness.json (unless OUT.h5 exists: then only reads it) and prints
per k_n the largest |energy residual| of float32 over double's and the wall force's x noise
(standard deviation over the mean |Fz|) of float32 over double's: the measurement behind
contact_precision auto's bound (engine/dem/README.md, "Contact precision"). About 10 s on 2 cores.
Environment: SILODYN (default build/bin/silodyn under the repository root).
"""
import os
import subprocess
import sys

import h5py
import numpy as np

root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
out = sys.argv[1] if len(sys.argv) > 1 else "precision-stiffness.h5"
if not os.path.exists(out):
    binary = os.environ.get("SILODYN", os.path.join(root, "build", "bin", "silodyn"))
    subprocess.run([binary, "run", os.path.join(root, "tests", "bench", "precision_stiffness.json"), "-o", out,
                    "--progress", "none"], check=True, stdout=subprocess.DEVNULL)
with h5py.File(out, "r") as f:
    names = list(f["cases"])
    ks = sorted({n.rsplit("-", 1)[0] for n in names}, key=lambda k: float(k[1:]))
    print("k_n [N/m]  residual float32/double  Fx noise float32/double")
    for k in ks:
        row = {}
        for p in ("float32", "double"):
            g = f["cases"][f"{k}-{p}"]
            w, e = g["cargo"]["wrench"][:], g["cargo"]["energy"][:]
            row[p] = (np.max(np.abs(e[:, 6])), np.std(w[:, 0]) / np.mean(np.abs(w[:, 2])))
        print(f"{float(k[1:]):9.0e}  {row['float32'][0] / row['double'][0]:24.3g}  {row['float32'][1] / row['double'][1]:24.3g}")
