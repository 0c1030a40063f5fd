#!/usr/bin/python3
"""Rear-wheel friction margin of braking cases: the table in studies/README.md.

    /usr/bin/python3 studies/lock_margin.py RESULT.h5 [--cases PATTERN]

For each braking case: the rear-left wheel's normal load and the friction it uses
(-Fx / Fz) at the pitch dip after brake onset (lowest rear load between 0.3 and 0.9 s) and in
steady braking (t = 2 s), next to the tyre model's peak friction at that load,
mu_x0 (1 + mu_x_load dfz) per tyre (engine/vehicle/tyre.cpp), read from the case's vehicle.
Only cases whose status is ok are listed; one that ended before 2 s shows "-" for the steady
columns (its last sample is not steady braking). Exit 0 ok, 2 a missing or unreadable file.
"""
import argparse
import fnmatch
import json
import sys
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def vehicle_of(scene):
    v = scene.get("vehicle", "paper_truck")
    if isinstance(v, dict):
        return v
    path = Path(v) if ("/" in v or v.endswith(".json")) else ROOT / "studies" / "vehicles" / f"{v}.json"
    return json.loads(path.read_text())


def peak_friction(vehicle, fz_station):
    t = vehicle["tyre"]
    per_tyre = fz_station / (2 if vehicle.get("rear_twin_tyres") else 1)
    dfz = (per_tyre - t["nominal_load_N"]) / t["nominal_load_N"]
    return vehicle.get("road_friction_scale", 1.0) * t["mu_x0"] * (1 + t["mu_x_load"] * dfz)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("result", type=Path)
    ap.add_argument("--cases", default="*")
    a = ap.parse_args()
    try:
        return table(a)
    except (OSError, KeyError) as e:
        print(f"lock_margin.py: {a.result}: not a silodyn results file ({e})", file=sys.stderr)
        return 2


def table(a):
    with h5py.File(a.result, "r") as f:
        print("| case | rear Fz at the pitch dip [kN] | friction used at the dip | available there "
              "| steady rear Fz [kN] | friction used, steady | available, steady |")
        print("|---|---|---|---|---|---|---|")
        for name in sorted(f["cases"]):
            g = f["cases"][name]
            scene = json.loads(g.attrs["scene"])
            if not fnmatch.fnmatchcase(name, a.cases) or scene["maneuver"]["type"] != "braking" or "wheels" not in g:
                continue
            status = g.attrs.get("status", b"ok")
            if (status.decode() if isinstance(status, bytes) else str(status)) != "ok":
                print(f"lock_margin.py: {name}: left out, its status is {status!r}", file=sys.stderr)
                continue
            veh = vehicle_of(scene)
            t = g["time"][:]
            fz, fx = g["wheels/Fz"][:, 2], g["wheels/Fx"][:, 2]
            window = (t > 0.3) & (t < 0.9)
            i = int(np.argmin(np.where(window, fz, np.inf)))
            j = int(np.searchsorted(t, 2.0))
            steady = "| %.1f | %.3f | %.3f |" % (fz[j] / 1e3, -fx[j] / fz[j], peak_friction(veh, fz[j])) \
                if j < len(t) else "| - | - | - |"  # (stopped before 2 s)
            print("| %s | %.1f | %.3f | %.3f %s" % (
                name, fz[i] / 1e3, -fx[i] / fz[i], peak_friction(veh, fz[i]), steady))
    return 0


if __name__ == "__main__":
    sys.exit(main())
