#!/usr/bin/python3
"""Figures from a silodyn results file (layout: schemas/results.md).

    /usr/bin/python3 studies/plot.py RESULT.h5 [-o OUTDIR] [--cases PATTERN]

Writes into OUTDIR (default: <result stem>_plots/ beside the file) and prints each path:
  <case>.png             the case's time series: speed, longitudinal deceleration, wheel
                         speeds, wheel normal loads; lane change: roll angle and lateral
                         acceleration too; cargo: cog shift and the cargo force Fx, Fy on the tank
  compare_<maneuver>.png the cases of one maneuver overlaid (granular solid, rigid dashed)
  metrics.png            one bar chart per metric of /study/summary, a bar per case
  work_precision.png     files from `silodyn convergence` (a /convergence group): per metric
                         and series, |relative error| against wall time (log-log), a line per
                         ladder, the chaos band in grey (errors inside it are chaos), errors
                         of exactly 0 as triangles on the bottom edge
--cases keeps the cases whose name matches PATTERN (fnmatch, e.g. 'LC3-*'). Needs only h5py,
numpy and matplotlib. Exit codes: 0 ok, 1 nothing to plot, 2 not a readable results file.
"""
import argparse
import fnmatch
import json
import math
import sys
from pathlib import Path

import h5py
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)

VEHICLES_DIR = Path(__file__).resolve().parent / "vehicles"
RUN_FIELDS = {"name", "status", "wall_time_s", "particle_steps_per_s", "simulated_time_s"}
MANEUVER_BY_METRIC = {"stopping_distance": "braking", "mfdd": "braking", "peak_deceleration": "braking",
                      "peak_roll_angle": "lane_change", "cones_hit": "lane_change",
                      "lateral_acceleration": "steady_circle", "steady_yaw_rate": "step_steer"}
CARGO_STYLE = {"granular": "-", "rigid": "--"}


def text(value):
    """h5py returns str or bytes depending on how a string was stored."""
    return value.decode() if isinstance(value, bytes) else str(value)


def json_attr(group, name, default):
    try:
        return json.loads(text(group.attrs[name]))
    except (KeyError, ValueError):
        return default


def degrees(y, unit):
    return (np.degrees(y), "deg") if unit == "rad" else (y, unit)


class Case:
    def __init__(self, name, group, color):
        self.name, self.g, self.color = name, group, color
        self.status = text(group.attrs.get("status", "?"))
        self.error = text(group.attrs.get("error", ""))
        scene = json_attr(group, "scene", {})
        self.scene = scene if isinstance(scene, dict) else {}
        components = json_attr(group, "components", [])
        self.t = group["time"][...] if "time" in group else None
        metrics = list(group["metrics"]) if "metrics" in group else []
        maneuver = self.scene.get("maneuver")
        self.maneuver = (maneuver.get("type") if isinstance(maneuver, dict) else None) or next(
            (MANEUVER_BY_METRIC[m] for m in metrics if m in MANEUVER_BY_METRIC), "unknown")
        cargo = self.scene.get("cargo")
        self.cargo = (cargo.get("model") if isinstance(cargo, dict) else None) or next(
            (c.split(":", 1)[1] for c in components if str(c).startswith("cargo:")), "?")

    def has(self, path):
        return self.t is not None and len(self.t) > 0 and path in self.g

    def column(self, path, col, default):
        """One column of an n x k series by its `columns` name: (t, y, unit)."""
        ds = self.g[path]
        names = [text(c) for c in ds.attrs.get("columns", [])]
        y = ds[...]
        y = y[:, names.index(col) if col in names else default] if y.ndim == 2 else y
        n = min(len(self.t), len(y))  # in case a failed case's series differ in length
        return self.t[:n], y[:n], text(ds.attrs.get("units", "?")).split(",")[0].strip()

    def wheels(self, path):
        names = [text(c) for c in self.g[path].attrs.get("columns", [])] or ["FL", "FR", "RL", "RR"]
        return [(w,) + self.column(path, w, i) for i, w in enumerate(names)]

    def wheel_radius(self):
        vehicle = self.scene.get("vehicle", "paper_truck")
        if isinstance(vehicle, str) and "/" not in vehicle and not vehicle.endswith(".json"):
            try:
                vehicle = json.loads((VEHICLES_DIR / (vehicle + ".json")).read_text())
            except (OSError, ValueError):
                return None
        try:
            return float(vehicle["tyre"]["unloaded_radius_m"])
        except (TypeError, KeyError, ValueError):
            return None


# Quantities: each function gives ([(label, t, y), ...], unit) of one case.
def speed(c):
    t, y, unit = c.column("vehicle/speed", None, 0)
    return [("", t, y)], unit


def decel(c):
    t, y, unit = c.column("vehicle/acceleration", None, 0)
    return [("", t, -y)], unit  # braking: acceleration < 0


def lat_acc(c):
    t, y, unit = c.column("vehicle/acceleration", None, 1)
    return [("", t, y)], unit


def roll(c):
    t, y, unit = c.column("vehicle/attitude", None, 0)
    y, unit = degrees(y, unit)
    return [("", t, y)], unit


def wheel_speed(c):
    r, wheels = c.wheel_radius(), c.wheels("wheels/omega")
    lines = [(w, t, y * r if r else y) for w, t, y, _ in wheels]
    if r and c.has("vehicle/speed"):
        lines.append(("vehicle",) + c.column("vehicle/speed", None, 0)[:2])
    unit = wheels[0][3]
    return lines, ("m/s" if r and unit == "rad/s" else unit)


def wheel_loads(c, which=None, reduce=None, label=""):
    wheels = [w for w in c.wheels("wheels/Fz") if which is None or w[0] in which]
    if reduce is None:
        return [(w, t, y) for w, t, y, _ in wheels], wheels[0][3]
    return [(label, wheels[0][1], reduce([w[2] for w in wheels], axis=0))], wheels[0][3]


def cog_shift(c, axes="xy"):
    lines = []
    for ax in axes:
        t, y, unit = c.column("cargo/cog", ax, "xyz".index(ax))
        lines.append((ax, t, y - y[0]))
    return lines, unit


def cargo_force(c, components=("Fx", "Fy")):
    lines = []
    for name in components:
        t, y, unit = c.column("cargo/wrench", name, ("Fx", "Fy").index(name))
        lines.append((name, t, y))
    return lines, unit


ENERGY_COLUMNS = ("kinetic", "elastic", "potential", "frame_work", "damping", "friction", "residual")


def cargo_energy(c):
    """The cargo's energy balance (schemas/results.md cargo/energy), one line per column."""
    lines = []
    for i, name in enumerate(ENERGY_COLUMNS):
        t, y, unit = c.column("cargo/energy", name, i)
        lines.append((name, t, y))
    return lines, unit


QUANTITIES = {  # name -> (title, dataset it needs, function)
    "speed": ("vehicle speed", "vehicle/speed", speed),
    "decel": ("longitudinal deceleration", "vehicle/acceleration", decel),
    "lat_acc": ("lateral acceleration", "vehicle/acceleration", lat_acc),
    "roll": ("roll angle", "vehicle/attitude", roll),
    "wheel_speed": ("wheel speeds", "wheels/omega", wheel_speed),
    "Fz": ("wheel normal loads Fz", "wheels/Fz", wheel_loads),
    "Fz_front": ("front normal load (mean FL, FR)", "wheels/Fz", lambda c: wheel_loads(c, ("FL", "FR"), np.mean)),
    "Fz_rear": ("rear normal load (mean RL, RR)", "wheels/Fz", lambda c: wheel_loads(c, ("RL", "RR"), np.mean)),
    "Fz_min": ("lowest wheel normal load", "wheels/Fz", lambda c: wheel_loads(c, None, np.min)),
    "cog_shift": ("cargo cog shift from the start (tank frame)", "cargo/cog", cog_shift),
    "cog_x": ("cargo cog x shift", "cargo/cog", lambda c: cog_shift(c, "x")),
    "cog_y": ("cargo cog y shift", "cargo/cog", lambda c: cog_shift(c, "y")),
    "wrench": ("cargo force on the tank (tank axes)", "cargo/wrench", cargo_force),
    "wrench_Fx": ("cargo force on the tank Fx", "cargo/wrench", lambda c: cargo_force(c, ("Fx",))),
    "wrench_Fy": ("cargo force on the tank Fy", "cargo/wrench", lambda c: cargo_force(c, ("Fy",))),
    "energy": ("cargo energy balance (tank frame, since the start)", "cargo/energy", cargo_energy),
}
CASE_PANELS = {"lane_change": ["speed", "lat_acc", "roll", "decel", "wheel_speed", "Fz", "cog_shift", "wrench",
                               "energy"]}
CASE_PANELS_DEFAULT = ["speed", "decel", "wheel_speed", "Fz", "cog_shift", "wrench", "energy"]
COMPARE_PANELS = {"braking": ["speed", "decel", "Fz_front", "Fz_rear", "cog_x", "wrench_Fx"],
                  "lane_change": ["lat_acc", "roll", "Fz_min", "speed", "cog_y", "wrench_Fy"]}
COMPARE_PANELS_DEFAULT = ["speed", "Fz_rear", "cog_x", "wrench_Fx"]


def grid(n, ncols, width=12.0, row_height=3.0):
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, row_height * nrows + 0.6), squeeze=False)
    axes = axes.ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, axes[:n]


def legend_on_top(fig, handles, labels, title, ncol):
    """A figure legend with the figure's title above the subplots (tight_layout leaves room)."""
    ncol = max(1, min(len(labels), ncol))
    fig.legend(handles, labels, loc="upper center", ncol=ncol, fontsize=9, title=title,
               title_fontsize=11, bbox_to_anchor=(0.5, 1.0), frameon=False)
    height = 0.45 + 0.22 * math.ceil(len(labels) / ncol)  # inches: title + legend rows
    fig.tight_layout(rect=(0, 0, 1, 1 - height / fig.get_figheight()))


def save(fig, path):
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(path)


def plot_case(case, outdir):
    names = [q for q in CASE_PANELS.get(case.maneuver, CASE_PANELS_DEFAULT) if case.has(QUANTITIES[q][1])]
    if not names:
        print(f"note: skipping {case.name}: none of the series this script plots")
        return False
    fig, axes = grid(len(names), 2)
    wheel_colors = {"FL": "tab:blue", "FR": "tab:orange", "RL": "tab:green", "RR": "tab:red", "vehicle": "k"}
    for ax, q in zip(axes, names):
        title, _, fn = QUANTITIES[q]
        lines, unit = fn(case)
        for label, t, y in lines:
            ax.plot(t, y, label=label or None, color=wheel_colors.get(label),
                    linestyle="--" if label == "vehicle" else "-", linewidth=1.2)
        ax.set(title=title, xlabel="time [s]", ylabel=f"[{unit}]")
        ax.grid(alpha=0.3)
        if len(lines) > 1:
            ax.legend(fontsize=8, ncol=min(len(lines), 4))
    status = "" if case.status == "ok" else f" [{case.status}: {case.error}]"
    fig.suptitle(f"{case.name}: {case.maneuver}, {case.cargo} cargo{status}")
    fig.tight_layout()
    save(fig, outdir / f"{case.name}.png")
    return True


def plot_compare(maneuver, cases, outdir):
    names = [q for q in COMPARE_PANELS.get(maneuver, COMPARE_PANELS_DEFAULT)
             if any(c.has(QUANTITIES[q][1]) for c in cases)]
    fig, axes = grid(len(names), 2)
    legend = {}
    for ax, q in zip(axes, names):
        title, needs, fn = QUANTITIES[q]
        for c in cases:
            if c.has(needs):
                lines, unit = fn(c)
                label, t, y = lines[0]
                legend[c.name], = ax.plot(t, y, color=c.color, linestyle=CARGO_STYLE.get(c.cargo, ":"), linewidth=1.2)
        ax.set(title=title, xlabel="time [s]", ylabel=f"[{unit}]")
        ax.grid(alpha=0.3)
    legend_on_top(fig, list(legend.values()), list(legend), f"{maneuver}: {len(cases)} case(s) (solid: granular, dashed: rigid)", 4)
    save(fig, outdir / f"compare_{maneuver}.png")


def plot_metrics(f, cases, outdir):
    if "study/summary" not in f:
        print("note: no /study/summary, no metrics.png")
        return
    table, colors = f["study/summary"][...], {c.name: c.color for c in cases}
    units = json_attr(f["study/summary"], "units", {})
    rows = [i for i, n in enumerate(table["name"]) if text(n) in colors]
    fields = [k for k in table.dtype.names if k not in RUN_FIELDS and table.dtype[k].kind == "f"
              and np.isfinite(table[k][rows]).any()]
    if not fields:
        print("note: no metrics for the selected cases, no metrics.png")
        return
    names = [text(table["name"][i]) for i in rows]
    fig, axes = grid(len(fields), 4, width=14.0, row_height=2.3)
    for ax, k in zip(axes, fields):
        values, unit = degrees(table[k][rows], units.get(k, "?"))
        x = np.arange(len(rows))
        ok = np.isfinite(values)
        ax.bar(x[ok], values[ok], color=[colors[n] for n, o in zip(names, ok) if o])
        for xi, v in zip(x, values):  # a missing bar says why; a zero bar says 0
            if not np.isfinite(v) or v == 0:
                ax.text(xi, 0, "n/a" if not np.isfinite(v) else "0", ha="center", va="bottom", fontsize=7, color="0.4")
        if not np.any(values[ok]):
            ax.set_ylim(0, 1)
        ax.set_title(f"{k} [{unit}]", fontsize=9)
        ax.set_xticks(x, [""] * len(x))
        ax.set_xlim(-0.6, len(x) - 0.4)
        ax.tick_params(labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colors[n]) for n in names]
    study = text(f.attrs.get("study_name", "?"))
    legend_on_top(fig, handles, names, f"metrics of study {study} (n/a: the case has no such metric)", 6)
    save(fig, outdir / "metrics.png")


# The table's chaos band (engine/convergence): a rung's error is the difference of two chaotic
# runs, so an error within 2 sqrt(2) seed standard deviations cannot be told from chaos.
CHAOS_BAND = 2.0 * math.sqrt(2.0)


def work_precision_data(f):
    """What work_precision.png draws, per quantity ("rel_error.<metric>" or "rel_rms.<series>"):
    {"ladders": {ladder: {"points": [(cost, |error|, rung)], "zeros": [(cost, rung)]}},
     "band": the seed spread as a relative error or None, "reference_cost": float or None}.
    An error of exactly 0 (a setting without effect on the scene) cannot sit on a log axis; it is
    kept apart in "zeros" and drawn on the axis' bottom edge rather than dropped."""
    conv = f["convergence"]
    rungs = [(n, g) for n, g in conv.items() if isinstance(g, h5py.Group)]
    ref = conv.get("reference")
    ref_value = {k[len("value."):]: float(v) for k, v in (ref.attrs.items() if ref is not None else [])
                 if k.startswith("value.")}
    quantities = []
    for n, g in rungs:
        for k in g.attrs:
            if (k.startswith("rel_error.") or k.startswith("rel_rms.")) and k not in quantities:
                quantities.append(k)
    # the cost of a setting: its maneuver loop's wall time (files since session 26), not the
    # case's, which includes settling a bed (the first case of each bed pays it)
    cost = "run_time_s" if all("run_time_s" in g.attrs for n, g in rungs if "wall_time_s" in g.attrs) else "wall_time_s"
    ladders = list(dict.fromkeys(text(g.attrs.get("ladder", "")) for n, g in rungs))
    ladders = [l for l in ladders if l and l != "seed"]
    out = {"cost": cost, "ladders": ladders, "quantities": {}}
    for q in quantities:
        per_ladder = {}
        for lad in ladders:
            pts, zeros = [], []
            for n, g in rungs:
                if text(g.attrs.get("ladder", "")) != lad or q not in g.attrs or cost not in g.attrs:
                    continue
                e = abs(float(g.attrs[q]))
                if e > 0:
                    pts.append((float(g.attrs[cost]), e, n))
                elif e == 0:
                    zeros.append((float(g.attrs[cost]), n))
            per_ladder[lad] = {"points": sorted(pts), "zeros": sorted(zeros)}
        kind, name = q.split(".", 1)
        band = None
        if kind == "rel_error" and f"seed_std.{name}" in conv.attrs and ref_value.get(name):
            band = CHAOS_BAND * float(conv.attrs[f"seed_std.{name}"]) / abs(ref_value[name])
        elif kind == "rel_rms" and f"seed_rel_rms.{name}" in conv.attrs:
            band = float(conv.attrs[f"seed_rel_rms.{name}"])
        out["quantities"][q] = {"ladders": per_ladder, "band": band if band and band > 0 else None}
    out["reference_cost"] = float(ref.attrs[cost]) if ref is not None and cost in ref.attrs else None
    return out


def plot_work_precision(f, outdir):
    """|relative error| against wall time for every rung of a convergence file."""
    data = work_precision_data(f)
    if not data["quantities"]:
        print("note: /convergence has no errors, no work_precision.png")
        return
    cost_label = "maneuver wall time [s]" if data["cost"] == "run_time_s" else "case wall time [s]"
    ladders = data["ladders"]
    palette = plt.get_cmap("tab10").colors
    fig, axes = grid(len(data["quantities"]), 3, width=13.0, row_height=3.0)
    any_zero = False
    for ax, (q, d) in zip(axes, data["quantities"].items()):
        for i, lad in enumerate(ladders):
            pts = d["ladders"][lad]["points"]
            if pts:
                ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", color=palette[i % len(palette)], label=lad, ms=4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        if data["reference_cost"] is not None:
            ax.axvline(data["reference_cost"], color="0.3", ls=":", lw=1)
        if d["band"]:
            ax.axhspan(ax.get_ylim()[0] if ax.get_ylim()[0] > 0 else d["band"] * 1e-3, d["band"], color="0.85", zorder=0)
        # errors of exactly 0 on the bottom edge, in the ladder's colour (axes coordinates in y)
        for i, lad in enumerate(ladders):
            zeros = d["ladders"][lad]["zeros"]
            if zeros:
                any_zero = True
                ax.plot([z[0] for z in zeros], [0.0] * len(zeros), "v", color=palette[i % len(palette)], ms=6,
                        transform=ax.get_xaxis_transform(), clip_on=False)
        kind, name = q.split(".", 1)
        ax.set_title(("metric " if kind == "rel_error" else "series ") + name, fontsize=9)
        ax.set_xlabel(cost_label, fontsize=8)
        ax.set_ylabel("|relative error|", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3, which="both")
    handles = [plt.Line2D([], [], color=palette[i % len(palette)], marker="o") for i in range(len(ladders))]
    labels = list(ladders)
    handles.append(plt.Rectangle((0, 0), 1, 1, color="0.85"))
    labels.append("chaos band (metrics: 2 sqrt(2) seed std; series: largest seed RMS)")
    if any_zero:
        handles.append(plt.Line2D([], [], color="0.3", marker="v", ls=""))
        labels.append("error exactly 0 (no effect on this scene)")
    study = text(f.attrs.get("study_name", "?"))
    legend_on_top(fig, handles, labels,
                  f"work-precision of {study}: error against the reference (dotted: its wall time)", 6)
    save(fig, outdir / "work_precision.png")


def fail(message):
    print(f"plot.py: {message}", file=sys.stderr)
    sys.exit(2)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("result", type=Path, help="results file written by silodyn run / merge")
    parser.add_argument("-o", "--outdir", type=Path, help="output directory (default: <stem>_plots/ beside RESULT)")
    parser.add_argument("--cases", default="*", help="fnmatch pattern of the case names to plot (default: all)")
    parser.add_argument("--no-per-case", action="store_true", help="only the comparison and metric figures")
    args = parser.parse_args(argv)
    if not args.result.is_file():
        fail(f"{args.result}: no such file")
    if not h5py.is_hdf5(args.result):
        fail(f"{args.result}: not an HDF5 file")
    try:
        f = h5py.File(args.result, "r")
    except OSError as e:
        fail(f"{args.result}: cannot open: {e}")
    with f:
        if text(f.attrs.get("format", "")) != "silodyn-results" or "cases" not in f:
            fail(f"{args.result}: not a silodyn results file (root attribute format != 'silodyn-results')")
        if int(f.attrs.get("format_version", 0)) != 1:
            print(f"warning: format_version {f.attrs.get('format_version')} (this script reads 1)", file=sys.stderr)
        groups = sorted(f["cases"].items(), key=lambda kv: int(kv[1].attrs.get("index", 0)))
        groups = [(n, g) for n, g in groups if fnmatch.fnmatchcase(n, args.cases)]
        if not groups:
            print(f"plot.py: no case matches --cases '{args.cases}'", file=sys.stderr)
            return 1
        palette = plt.get_cmap("tab10").colors
        cases = [Case(n, g, palette[i % len(palette)]) for i, (n, g) in enumerate(groups)]
        outdir = args.outdir or args.result.parent / f"{args.result.stem}_plots"
        try:
            outdir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            fail(f"-o {outdir}: cannot make the output directory ({e.strerror}; allowed: a directory that exists "
                 "or can be created)")
        def figures():  # what is in outdir, so that "nothing plotted" can be told
            return {p: p.stat().st_mtime_ns for p in outdir.glob("*.png")}
        before = figures()
        plotted = []
        for c in cases:
            if c.t is None or len(c.t) == 0:
                print(f"note: skipping {c.name} ({c.status}{': ' + c.error if c.error else ''}): no time series")
            elif args.no_per_case or plot_case(c, outdir):
                plotted.append(c)
        for maneuver in dict.fromkeys(c.maneuver for c in plotted):
            plot_compare(maneuver, [c for c in plotted if c.maneuver == maneuver], outdir)
        plot_metrics(f, cases, outdir)
        if "convergence" in f:
            plot_work_precision(f, outdir)
        if figures() == before:
            print(f"plot.py: nothing to plot in {args.result} (cases {args.cases!r}: no time series, no metrics)",
                  file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
