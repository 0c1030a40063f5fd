#!/usr/bin/python3
"""A real results file opens in xarray (h5netcdf backend) without options (schemas/results.md).

Runs `silodyn run tests/data/tiny_study.json` into a temporary directory, then opens every
case group and every series group (vehicle, wheels, cargo) with
`xr.open_dataset(path, engine="h5netcdf", group=...)` and compares what xarray sees with what
h5py reads: dimensions ("time", "<name>_column"), the time coordinate, the column labels, the
units attributes, the values (no NaN).

Runs with /usr/bin/python3 (Debian's h5py, numpy, xarray, h5netcdf); no pytest. CTest sets
SILODYN_BIN (the silodyn executable, required) and SILODYN_SOURCE_DIR (the repository root;
default: this file's parent directory's parent).
"""
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.dont_write_bytecode = True  # no __pycache__ in the source tree

import h5py  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

SOURCE = Path(os.environ.get("SILODYN_SOURCE_DIR", Path(__file__).resolve().parent.parent))
STUDY = SOURCE / "tests" / "data" / "tiny_study.json"
# tiny_study.json: `unsettled` fails on purpose (overlap guard), the others are ok.
EXPECTED_STATUS = {"granular": "ok", "rigid": "ok", "empty": "ok", "unsettled": "failed"}
EXPECTED_GROUPS = {"granular": ["vehicle", "wheels", "cargo"], "rigid": ["vehicle", "wheels", "cargo"],
                   "empty": ["vehicle", "wheels"]}
WHEELS = ["FL", "FR", "RL", "RR"]
EXPECTED_COLUMNS = {  # group/name -> column labels of the 2-D series
    "vehicle/position": ["x", "y"], "vehicle/acceleration": ["longitudinal", "lateral"],
    "vehicle/attitude": ["roll", "pitch", "yaw"],
    "wheels/Fz": WHEELS, "wheels/Fx": WHEELS, "wheels/Fy": WHEELS, "wheels/omega": WHEELS,
    "wheels/slip_x": WHEELS, "wheels/brake_torque": WHEELS,
    "cargo/cog": ["x", "y", "z"], "cargo/wrench": ["Fx", "Fy", "Fz", "Mx", "My", "Mz"],
    "cargo/energy": ["kinetic", "elastic", "potential", "frame_work", "damping", "friction", "residual"],
}
failures = []


def check(condition, message):
    if not condition:
        failures.append(message)
        print("FAIL:", message)
    return condition


def text(v):
    return v.decode() if isinstance(v, bytes) else str(v)


def is_scale(ds):
    return text(ds.attrs.get("CLASS", b"")) == "DIMENSION_SCALE"


def check_series_group(path, f, case, group, time):
    where = f"cases/{case}/{group}"
    try:
        ds = xr.open_dataset(path, engine="h5netcdf", group=where)  # no options
    except Exception as e:  # noqa: BLE001 - report any failure to open as a test failure
        check(False, f"{where}: xr.open_dataset failed: {type(e).__name__}: {e}")
        return
    with ds:
        h5 = f[where]
        series = [n for n in h5 if not is_scale(h5[n])]
        scales = [n for n in h5 if is_scale(h5[n])]
        check(sorted(ds.data_vars) == sorted(series),
              f"{where}: xarray variables {sorted(ds.data_vars)}, h5py series {sorted(series)}")
        check(len(series) > 0, f"{where}: no series")
        expected_scales = sorted(f"{n}_column" for n in series if h5[n].ndim == 2)
        check(sorted(scales) == expected_scales, f"{where}: scales {sorted(scales)}, expected {expected_scales}")
        check(ds.sizes.get("time") == len(time), f"{where}: time dimension {ds.sizes.get('time')}, "
                                                 f"expected {len(time)}")
        # The documented way to get the time coordinate: from the case group (schemas/results.md).
        if "time" not in ds.coords:
            case_ds = xr.open_dataset(path, engine="h5netcdf", group=f"cases/{case}")
            ds = ds.assign_coords(time=case_ds["time"])
            case_ds.close()
        check(np.array_equal(ds["time"].values, time), f"{where}: time coordinate differs from h5py's time")
        check(ds["time"].attrs.get("units") == "s", f"{where}: time units {ds['time'].attrs.get('units')!r}")
        for name in series:
            v = ds[name]
            d = h5[name]
            label = f"{where}/{name}"
            units = v.attrs.get("units")
            check(isinstance(units, str) and units != "" and units == text(d.attrs["units"]),
                  f"{label}: units attribute {units!r}, h5py {d.attrs.get('units')!r}")
            values = v.values
            check(values.dtype == np.float64, f"{label}: dtype {values.dtype}")
            check(not np.isnan(values).any(), f"{label}: NaN in the values")
            check(np.array_equal(values, d[()]), f"{label}: values differ from h5py's")
            if d.ndim == 1:
                check(v.dims == ("time",), f"{label}: dims {v.dims}, expected ('time',)")
                check(f"{group}/{name}" not in EXPECTED_COLUMNS, f"{label}: expected a 2-D series")
                continue
            col = f"{name}_column"
            check(v.dims == ("time", col), f"{label}: dims {v.dims}, expected ('time', {col!r})")
            labels = [text(c) for c in ds[col].values] if col in ds.coords else None
            check(labels == [text(c) for c in d.attrs["columns"]],
                  f"{label}: xarray column labels {labels}, h5py columns attribute {list(d.attrs['columns'])}")
            check(labels == EXPECTED_COLUMNS.get(f"{group}/{name}"),
                  f"{label}: column labels {labels}, expected {EXPECTED_COLUMNS.get(f'{group}/{name}')}")
            # Selecting by label works: the point of the column scale.
            if labels:
                check(np.array_equal(v.sel({col: labels[-1]}).values, d[:, -1]),
                      f"{label}: .sel({col}={labels[-1]!r}) differs from h5py's last column")


def main():
    bin_path = os.environ.get("SILODYN_BIN")
    if not bin_path:
        print("FAIL: SILODYN_BIN is not set (the silodyn executable; ctest sets it)", file=sys.stderr)
        return 1
    if not os.access(bin_path, os.X_OK):
        print(f"FAIL: SILODYN_BIN={bin_path} is not an executable", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "tiny.h5"
        cmd = [bin_path, "run", str(STUDY), "-o", str(path), "--no-cache", "--progress", "none"]
        r = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=600)
        # Exit 1: one case (unsettled) fails on purpose; the file is still written.
        check(r.returncode == 1, f"{' '.join(cmd)}: exit {r.returncode} (expected 1)\n{r.stdout}\n{r.stderr}")
        if not check(path.is_file(), f"{path} not written"):
            return 1
        with h5py.File(path, "r") as f:
            status = {c: text(f["cases"][c].attrs["status"]) for c in f["cases"]}
            check(status == EXPECTED_STATUS, f"case status {status}, expected {EXPECTED_STATUS}")
            for case, st in status.items():
                if st != "ok":
                    continue
                time = f[f"cases/{case}/time"][()]
                check(len(time) > 0, f"cases/{case}/time is empty")
                # The case group: attributes and the time coordinate.
                try:
                    with xr.open_dataset(path, engine="h5netcdf", group=f"cases/{case}") as ds:
                        check(ds["time"].dims == ("time",) and "time" in ds.indexes,
                              f"cases/{case}: time is not an indexed coordinate")
                        check(np.array_equal(ds["time"].values, time), f"cases/{case}: time differs from h5py's")
                        check(ds.attrs.get("status") == "ok", f"cases/{case}: status attribute {ds.attrs.get('status')!r}")
                except Exception as e:  # noqa: BLE001
                    check(False, f"cases/{case}: xr.open_dataset failed: {type(e).__name__}: {e}")
                groups = [g for g in ("vehicle", "wheels", "cargo") if g in f[f"cases/{case}"]]
                check(groups == EXPECTED_GROUPS.get(case), f"cases/{case}: groups {groups}, "
                                                           f"expected {EXPECTED_GROUPS.get(case)}")
                for group in groups:
                    check_series_group(path, f, case, group, time)
    print("FAILED" if failures else "ok", f"({len(failures)} failure(s))" if failures else "")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
