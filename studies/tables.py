#!/usr/bin/env python3
"""tables.py -- the paper studies' result tables of studies/README.md, from a results file.

Usage: /usr/bin/python3 studies/tables.py RESULT.h5
Prints one Markdown table per maneuver found in the file (the case's scene says which):
braking cases and lane-change cases, in case order, with the columns and units
studies/README.md shows (angles in degrees, loads in kN). A case without the metric of its
column shows "–" (a braking case that did not stop has no stopping_distance); a case with no
metrics at all (failed, refused) is left out. Cases of other maneuvers (steady circle, step
steer, tank deceleration) have no table here: a note on stderr counts them (plot.py draws
them). Exit 0 ok, 2 a missing or unreadable file.
"""
import json
import math
import sys

import h5py

# (header, metric, scale, format); scale None: the value as it is
BRAKING = [
    ("stopping_distance [m]", "stopping_distance", None, "{:.2f}"),
    ("mfdd [m/s^2]", "mfdd", None, "{:.2f}"),
    ("rear_axle_locked", "rear_axle_locked", None, "{:.0f}"),
    ("min_rear_normal_load [kN]", "min_rear_normal_load", 1e-3, "{:.1f}"),
    ("peak_pitch_angle [deg]", "peak_pitch_angle", 180 / math.pi, "{:.2f}"),
    ("cargo_cog_x_shift [m]", "cargo_cog_x_shift", None, "{:.3f}"),
]
LANE_CHANGE = [
    ("peak_roll_angle [deg]", "peak_roll_angle", 180 / math.pi, "{:.2f}"),
    ("peak_load_transfer_ratio", "peak_load_transfer_ratio", None, "{:.3f}"),
    ("min_normal_load [kN]", "min_normal_load", 1e-3, "{:.1f}"),
    ("peak_lateral_acceleration [m/s^2]", "peak_lateral_acceleration", None, "{:.2f}"),
    ("cones_hit", "cones_hit", None, "{:.0f}"),
    ("completed", "completed", None, "{:.0f}"),
    ("cargo_cog_y_shift [m]", "cargo_cog_y_shift", None, "{:.3f}"),
]


def table(cases, columns, maneuver):
    rows = [c for c in cases if c["maneuver"] == maneuver and c["metrics"]]
    if not rows:
        return None
    out = ["| case | " + " | ".join(h for h, *_ in columns) + " | wall time [s] |",
           "|" + "---|" * (len(columns) + 2)]
    for c in rows:
        cells = []
        for _, m, scale, fmt in columns:
            v = c["metrics"].get(m)
            cells.append("–" if v is None or math.isnan(v) else fmt.format(v * scale if scale else v))
        out.append(f"| {c['name']} | " + " | ".join(cells) + f" | {c['wall_time_s']:.1f} |")
    return "\n".join(out)


def main():
    if len(sys.argv) == 2 and sys.argv[1] in ("-h", "--help"):
        print(__doc__.strip())
        return 0
    if len(sys.argv) != 2:
        print(__doc__.strip().split("\n\n")[1], file=sys.stderr)
        return 2
    try:
        with h5py.File(sys.argv[1], "r") as f:
            cases = []
            for name, g in f["cases"].items():
                metrics = {m: float(d[()]) for m, d in g["metrics"].items()} if "metrics" in g else {}
                scene = g.attrs["scene"]
                scene = json.loads(scene.decode() if isinstance(scene, bytes) else scene)
                cases.append({"name": name, "index": int(g.attrs["index"]), "maneuver": scene["maneuver"]["type"],
                              "wall_time_s": float(g.attrs["wall_time_s"]), "metrics": metrics})
    except (OSError, KeyError, ValueError, TypeError) as e:
        print(f"tables.py: {sys.argv[1]}: not a silodyn results file ({e})", file=sys.stderr)
        return 2
    cases.sort(key=lambda c: c["index"])
    tables = [t for t in (table(cases, BRAKING, "braking"),
                          table(cases, LANE_CHANGE, "lane_change")) if t]
    others = [c["name"] for c in cases if c["maneuver"] not in ("braking", "lane_change")]
    if others:
        print(f"tables.py: {len(others)} case(s) of other maneuvers have no table here: " + ", ".join(others[:5])
              + (" ..." if len(others) > 5 else ""), file=sys.stderr)
    print("\n\n".join(tables))
    return 0


if __name__ == "__main__":
    sys.exit(main())
