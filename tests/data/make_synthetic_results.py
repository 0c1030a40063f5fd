#!/usr/bin/python3
"""Write a small synthetic silodyn results file that follows schemas/results.md.

    /usr/bin/python3 tests/data/make_synthetic_results.py OUT.h5

Four cases of a study "synthetic": a granular and a rigid braking case, a rigid ISO 3888-1
lane change and a failed case (attributes only: no series, no metrics). The numbers are
made up (smooth curves of the right size for the paper's truck), not simulated; the file
exists to develop and test readers such as studies/plot.py before the real writer.
"""
import json
import sys

import h5py
import numpy as np

G = 9.81
RADIUS = 0.538           # paper_truck tyre unloaded radius, m
M_TRUCK = 15010.0        # loaded truck, kg
FZ_FRONT, FZ_REAR = 6750 * G / 2, 8260 * G / 2   # static load per wheel, N
H_OVER_L = 1.273 / 3.1   # CoM height / wheelbase
WHEELS = ["FL", "FR", "RL", "RR"]
STR = h5py.string_dtype()

METRIC_INFO = {  # name -> (units, description)
    "stopping_distance": ("m", "distance travelled until standstill"),
    "distance": ("m", "distance travelled in the run"),
    "stopping_time": ("s", "time until standstill"),
    "mfdd": ("m/s^2", "mean fully developed deceleration (ECE R13)"),
    "peak_deceleration": ("m/s^2", "largest longitudinal deceleration"),
    "rear_axle_locked": ("1", "rear wheels locked (0 / 1)"),
    "front_axle_locked": ("1", "front wheels locked (0 / 1)"),
    "rear_lock_onset": ("s", "time the rear axle locked"),
    "min_rear_normal_load": ("N", "smallest rear wheel normal load"),
    "min_front_normal_load": ("N", "smallest front wheel normal load"),
    "peak_pitch_angle": ("rad", "largest pitch angle"),
    "peak_roll_angle": ("rad", "largest |roll angle|"),
    "peak_load_transfer_ratio": ("1", "largest |LTR| of front and rear"),
    "peak_ltr_front": ("1", "largest |LTR| front axle"),
    "peak_ltr_rear": ("1", "largest |LTR| rear axle"),
    "peak_lateral_acceleration": ("m/s^2", "largest |lateral acceleration|"),
    "min_normal_load": ("N", "smallest wheel normal load"),
    "cones_hit": ("1", "cones hit"),
    "completed": ("1", "course completed (0 / 1)"),
    "rollover": ("1", "rolled over (0 / 1)"),
    "wheel_lift_off": ("1", "a wheel lifted off (0 / 1)"),
    "cargo_cog_x_shift": ("m", "largest |cargo cog x shift| from the start"),
    "cargo_cog_y_shift": ("m", "largest |cargo cog y shift| from the start"),
    "max_overlap_fraction": ("1", "largest particle overlap / radius"),
}


def scene(maneuver, cargo):
    return {"vehicle": "paper_truck", "tank": {"preset": "box-1", "baffle_height_fraction": 1.0},
            "cargo": {"model": cargo, "mass_kg": 4700, "seed": 1},
            "maneuver": maneuver, "outputs": {"interval_s": 0.01, "snapshots_interval_s": 0}}


def braking(granular):
    """Full braking from 20 m/s; the granular bed surges forward and the rear axle locks."""
    t = np.arange(0.0, 6.0 + 1e-9, 0.01)
    a_max = 4.9 if granular else 4.6
    decel = a_max * np.clip(t / 0.4, 0, 1)                       # brake build-up 0.4 s
    if granular:
        decel = decel + 0.5 * np.sin(2 * np.pi * 1.3 * t) * np.exp(-t / 1.5) * (t > 0.4)
    v = np.maximum(20.0 - np.concatenate([[0], np.cumsum(0.5 * (decel[1:] + decel[:-1]) * 0.01)]), 0)
    stopped = v <= 0
    decel[stopped] = 0
    x = np.concatenate([[0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.01)])
    dfz = M_TRUCK * decel * H_OVER_L / 2                          # per wheel
    fz = np.column_stack([FZ_FRONT + dfz, FZ_FRONT + dfz * 1.01, FZ_REAR - dfz, FZ_REAR - dfz * 0.99])
    omega = np.column_stack([v / RADIUS] * 4)
    if granular:                                                  # rear lock at 1.2 s
        omega[:, 2:] *= np.clip(1 - (t[:, None] - 1.2) / 0.3, 0, 1)
    n = len(t)
    series = {
        "vehicle/position": (np.column_stack([x, np.zeros(n)]), "m"),
        "vehicle/speed": (v, "m/s"),
        "vehicle/acceleration": (np.column_stack([-decel, 0.02 * np.sin(3 * t)]), "m/s^2"),
        "vehicle/attitude": (np.column_stack([np.zeros(n), decel * 0.004, np.zeros(n)]), "rad"),
        "vehicle/yaw_rate": (np.zeros(n), "rad/s"),
        "vehicle/steer": (np.zeros(n), "rad"),
        "wheels/Fz": (fz, "N"), "wheels/omega": (omega, "rad/s"),
        "wheels/Fx": (-0.4 * fz * (decel[:, None] > 0), "N"), "wheels/Fy": (np.zeros((n, 4)), "N"),
        "wheels/slip_x": (np.where(omega * RADIUS < v[:, None] - 1e-9, -1 + omega * RADIUS / np.maximum(v[:, None], 1e-9), 0), "1"),
        "wheels/brake_torque": (np.array([10000.0, 10000, 5000, 5000]) * np.clip(t / 0.4, 0, 1)[:, None] * ~stopped[:, None], "N m"),
    }
    shift = (0.28 * (1 - np.exp(-np.maximum(t - 0.3, 0) / 0.5))) if granular else np.zeros(n)
    cog = np.column_stack([shift, 0.002 * np.sin(5 * t) if granular else np.zeros(n), 0.26 + 0.05 * shift])
    wrench = np.column_stack([4700 * decel, np.zeros(n), 4700 * G * np.ones(n), np.zeros(n), 4700 * decel * 0.3, np.zeros(n)])
    series["cargo/cog"] = (cog, "m")
    series["cargo/wrench"] = (wrench, "N, N m")
    if granular:
        series["cargo/kinetic_energy"] = (800 * np.exp(-((t - 1.0) / 0.6) ** 2), "J")
        series["cargo/contacts"] = (np.round(21000 + 800 * np.exp(-((t - 1.0) / 0.6) ** 2)), "1")
    i_stop = int(np.argmax(stopped)) if stopped.any() else n - 1
    metrics = {"stopping_distance": x[i_stop], "distance": x[-1], "stopping_time": t[i_stop],
               "mfdd": 0.97 * a_max, "peak_deceleration": decel.max(),
               "rear_axle_locked": float(granular), "front_axle_locked": 0.0}
    if granular:
        metrics["rear_lock_onset"] = 1.2
    metrics.update(min_rear_normal_load=fz[:, 2:].min(), min_front_normal_load=fz[:, :2].min(),
                   peak_pitch_angle=series["vehicle/attitude"][0][:, 1].max())
    if granular:
        metrics.update(cargo_cog_x_shift=np.abs(shift).max(), cargo_cog_y_shift=0.002, max_overlap_fraction=0.012)
    return t, series, metrics


def lane_change():
    """ISO 3888-1 double lane change at a held 20 m/s with rigid cargo."""
    t = np.arange(0.0, 5.0 + 1e-9, 0.01)
    n = len(t)
    ay = 3.2 * np.sin(2 * np.pi * (t - 1.0) / 2.2) * ((t > 1.0) & (t < 3.2)) * np.where(t < 2.1, 1, 0.8)
    roll = np.deg2rad(1.1) * ay
    v = 20.0 - 0.05 * np.abs(ay)
    yaw_rate = ay / v
    yaw = np.concatenate([[0], np.cumsum(yaw_rate[1:] * 0.01)])
    pos = np.column_stack([np.cumsum(v * 0.01), np.concatenate([[0], np.cumsum(20 * np.sin(yaw[1:]) * 0.01)])])
    dfz = M_TRUCK * ay * 1.273 / 1.66 / 2                         # per axle side, split
    fz = np.column_stack([FZ_FRONT - 0.45 * dfz, FZ_FRONT + 0.45 * dfz, FZ_REAR - 0.55 * dfz, FZ_REAR + 0.55 * dfz])
    series = {
        "vehicle/position": (pos, "m"), "vehicle/speed": (v, "m/s"),
        "vehicle/acceleration": (np.column_stack([-0.05 * np.gradient(np.abs(ay), t), ay]), "m/s^2"),
        "vehicle/attitude": (np.column_stack([roll, np.zeros(n), yaw]), "rad"),
        "vehicle/yaw_rate": (yaw_rate, "rad/s"), "vehicle/steer": (yaw_rate * 3.1 / 20, "rad"),
        "wheels/Fz": (fz, "N"), "wheels/omega": (np.column_stack([v / RADIUS] * 4), "rad/s"),
        "wheels/Fx": (np.zeros((n, 4)), "N"), "wheels/Fy": (fz * ay[:, None] / G, "N"),
        "wheels/slip_x": (np.zeros((n, 4)), "1"), "wheels/brake_torque": (np.zeros((n, 4)), "N m"),
        "cargo/cog": (np.column_stack([np.zeros(n), np.zeros(n), np.full(n, 0.26)]), "m"),
        "cargo/wrench": (np.column_stack([np.zeros(n), -4700 * ay, np.full(n, 4700 * G), 4700 * ay * 0.26, np.zeros(n), np.zeros(n)]), "N, N m"),
    }
    ltr_f = np.abs(fz[:, 0] - fz[:, 1]) / (fz[:, 0] + fz[:, 1])
    ltr_r = np.abs(fz[:, 2] - fz[:, 3]) / (fz[:, 2] + fz[:, 3])
    metrics = {"peak_roll_angle": np.abs(roll).max(), "peak_load_transfer_ratio": max(ltr_f.max(), ltr_r.max()),
               "peak_ltr_front": ltr_f.max(), "peak_ltr_rear": ltr_r.max(),
               "peak_lateral_acceleration": np.abs(ay).max(), "min_normal_load": fz.min(),
               "cones_hit": 0.0, "completed": 1.0, "rollover": 0.0, "wheel_lift_off": 0.0}
    return t, series, metrics


def write_case(cases, name, index, status, error, scn, components, run, t=None, series=None, metrics=None):
    g = cases.create_group(name)
    g.attrs["index"] = np.int64(index)
    g.attrs["status"] = status
    g.attrs["error"] = error
    g.attrs["parameters"] = json.dumps({"/cargo/model": scn["cargo"]["model"], "/maneuver/type": scn["maneuver"]["type"]})
    g.attrs["scene"] = json.dumps(scn)
    g.attrs["components"] = json.dumps(components)
    g.attrs["wall_time_s"], g.attrs["particle_steps_per_s"] = float(run[0]), float(run[1])
    g.attrs["simulated_time_s"] = float(t[-1]) if t is not None else 0.0
    g.attrs["particles"] = np.int64(run[2])
    if t is not None:
        ts = g.create_dataset("time", data=t, dtype="f8")
        ts.attrs["units"] = "s"
        ts.make_scale("time")                       # CLASS = DIMENSION_SCALE, NAME = time
        for path, (data, units) in (series or {}).items():
            data = np.asarray(data, dtype="f8")
            d = g.create_dataset(path, data=data, chunks=(min(len(t), 1024),) + data.shape[1:],
                                 shuffle=True, compression="gzip", compression_opts=4)
            d.attrs["units"] = units
            d.attrs["description"] = path.split("/")[-1].replace("_", " ")
            if path.startswith("wheels/"):
                d.attrs.create("columns", WHEELS, dtype=STR)
            elif path == "cargo/wrench":
                d.attrs.create("columns", ["Fx", "Fy", "Fz", "Mx", "My", "Mz"], dtype=STR)
            elif path == "cargo/cog":
                d.attrs.create("columns", ["x", "y", "z"], dtype=STR)
            d.dims[0].attach_scale(ts)
    for m, value in (metrics or {}).items():
        d = g.create_dataset("metrics/" + m, data=float(value), dtype="f8")
        d.attrs["units"], d.attrs["description"] = METRIC_INFO[m]
    return {"name": name, "status": status, "wall_time_s": run[0], "particle_steps_per_s": run[1],
            "simulated_time_s": float(t[-1]) if t is not None else 0.0, "metrics": metrics or {}}


def write(path):
    brk, lc = {"type": "braking", "speed_m_s": 20, "brake_torque_Nm": {"front": 10000, "rear": 5000}, "max_time_s": 15}, \
        {"type": "lane_change", "standard": "iso3888-1", "speed_m_s": 20, "iso1_offset_m": 3.5}
    dem = ["dem:linear", "dem:tangential_history", "walls:box", "bed_cache:hit"]
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "silodyn-results"
        f.attrs["format_version"] = np.int64(1)
        f.attrs["silodyn_version"] = "0.0.0-synthetic"
        f.attrs["created_utc"] = "2026-12-13T14:05:00Z"
        f.attrs["study_name"] = "synthetic"
        f.attrs["case_count"] = np.int64(4)
        definition = {"name": "synthetic", "description": "synthetic test data", "base": scene(brk, "granular"),
                      "sweep": {"cases": [{"name": "LC1-granular", "set": {}}, {"name": "LC1-rigid", "set": {"/cargo/model": "rigid"}},
                                          {"name": "ISO1-rigid", "set": {"/maneuver": lc, "/cargo/model": "rigid"}},
                                          {"name": "LC1-broken", "set": {}}]}}
        f.create_dataset("study/definition", data=json.dumps(definition), dtype=STR)
        cases = f.create_group("cases")
        rows = [
            write_case(cases, "LC1-granular", 0, "ok", "", scene(brk, "granular"),
                       ["truck", "brake_ramp", "cargo:granular"] + dem, (412.0, 2.1e6, 5000), *braking(True)),
            write_case(cases, "LC1-rigid", 1, "ok", "", scene(brk, "rigid"),
                       ["truck", "brake_ramp", "cargo:rigid"], (0.8, 0.0, 0), *braking(False)),
            write_case(cases, "ISO1-rigid", 2, "ok", "", scene(lc, "rigid"),
                       ["truck", "driver:path_follower", "cargo:rigid"], (0.7, 0.0, 0), *lane_change()),
            write_case(cases, "LC1-broken", 3, "failed", "DEM guard: particle left the tank at t = 0 s",
                       scene(brk, "granular"), ["truck", "brake_ramp", "cargo:granular"] + dem, (3.2, 0.0, 5000)),
        ]
        names = []                                    # metric fields in first-appearance order
        for r in rows:
            names += [m for m in r["metrics"] if m not in names]
        fixed = ["wall_time_s", "particle_steps_per_s", "simulated_time_s"]
        dtype = np.dtype([("name", STR), ("status", STR)] + [(k, "f8") for k in fixed + names])
        table = np.zeros(len(rows), dtype=dtype)
        for i, r in enumerate(rows):
            table[i]["name"], table[i]["status"] = r["name"], r["status"]
            for k in fixed:
                table[i][k] = r[k]
            for m in names:
                table[i][m] = r["metrics"].get(m, np.nan)
        s = f.create_dataset("study/summary", data=table)
        units = {"wall_time_s": "s", "particle_steps_per_s": "1/s", "simulated_time_s": "s"}
        units.update({m: METRIC_INFO[m][0] for m in names})
        s.attrs["units"] = json.dumps(units)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: make_synthetic_results.py OUT.h5")
    write(sys.argv[1])
    print(sys.argv[1])
