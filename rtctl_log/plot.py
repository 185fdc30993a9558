"""`rtctl-log plot`: PNG figures in the manner of the paper's figures 6-8, plus timing.

fig6: position and velocity errors vs time; fig7: acceleration error and torques;
fig8: path of D and the reference over the terrain map (mu as grey levels from the
``terrain.json`` attachment) with stroboscopic robot outlines; timing: histograms of wake
lateness and compute time (only when the log has them, i.e. not for simulations);
adaptation: the enhanced variant's estimates of m, I, mu, f_r against the plant's true values
(only when the ticks carry ``adaptation``; the truth when the log has it, see
:func:`load_truth`).
Figures are built on ``matplotlib.figure.Figure`` (Agg, no pyplot state) and returned, so the
tests can count axes; every PNG is FIGSIZE * DPI pixels.
"""
from __future__ import annotations

import importlib
import json
import math
from array import array
from pathlib import Path

import numpy as np

from .reader import Columns, CommandError, LogError, finish_replacing, loads, open_log, replacing

FIGSIZE, DPI = (10.0, 7.0), 100          # -> 1000 x 700 px
MAX_POINTS = 50_000                       # time series are decimated to about this many points
ATRV2 = {"robot_a": 0.37, "robot_b": 0.55, "robot_t": 0.315}
MOTORS = ("front-left", "front-right", "rear-right", "rear-left")
TAU_MAX = 125.0
NAN = float("nan")

_FIELDS = {  # column -> path in rtctl.Tick
    "t": ("t",), "ex": ("error", "ex"), "ey": ("error", "ey"), "evx": ("error", "evx"), "evy": ("error", "evy"),
    "eax": ("error", "eax"), "eay": ("error", "eay"), "pos": ("error", "pos_norm"),
    "rx": ("ref", "x"), "ry": ("ref", "y"), "X": ("estimate", "X"), "Y": ("estimate", "Y"),
    "theta": ("estimate", "theta"), "tl": ("tau_left_raw",), "tr": ("tau_right_raw",),
    "wake": ("wake_lateness_s",), "compute": ("compute_s",),
    "am": ("adaptation", "m"), "aI": ("adaptation", "I"), "amu": ("adaptation", "mu"), "afr": ("adaptation", "f_r"),
}
# the states in which the law runs; a tick in another carries zeros
LAW_STATES = ("RUNNING", "HOLDING")
_LAW_ONLY = ("ex", "ey", "evx", "evy", "eax", "eay", "pos", "rx", "ry", "tl", "tr")
ADAPTED = (("am", "m", "mass m [kg]"), ("aI", "I", "yaw inertia I [kg m$^2$]"),
           ("amu", "mu", r"lateral friction $\mu$"), ("afr", "f_r", "rolling resistance $f_r$"))


def add_arguments(p) -> None:
    p.add_argument("file")
    p.add_argument("-o", "--outdir", required=True, metavar="DIR", help="directory for the PNG files")
    p.add_argument("--strobe", type=float, metavar="S", help="seconds between robot outlines in fig8 (default: about 12 outlines)")
    p.add_argument("--truth", metavar="SIMLOG", help="simulator log (firmware-sim --log) with the plant's truth for the "
                   "adaptation figure (used automatically if FILE has /sim/truth)")


def run(args) -> int:
    for path, _ in plot(args.file, args.outdir, strobe=args.strobe, truth=args.truth):
        print(path)
    return 0


def _get(d, path):
    for k in path:
        if d is None:
            return NAN
        d = d.get(k)
    return NAN if d is None else float(d)


def load(path: str) -> dict:
    """Tick columns (and truth D, terrain, geometry) of one log as numpy arrays."""
    log = open_log(path)
    cols = Columns([*_FIELDS, "m0", "m1", "m2", "m3", "sat", "law"])
    app = dict(zip(cols.names, cols.append))
    items = [(app[k], p) for k, p in _FIELDS.items()]
    m_app = [app[f"m{i}"] for i in range(4)]
    truth_t, truth = array("d"), Columns(("zx", "zy", "mu", "f_r"))
    changes: list = []
    for topic, t_ns, data in log.messages(["/rtctl/tick", "/sim/truth"]):
        d = loads(data)
        if topic == "/sim/truth":
            truth_t.append(d["t"])
            for a, k in zip(truth.append, ("zx", "zy", "mu", "f_r")):
                a(_get(d, (k,)))
            continue
        for a, p in items:
            a(_get(d, p))
        m = d.get("motor_torque") or (None,) * 4
        for a, v in zip(m_app, m):
            a(NAN if v is None else float(v))
        app["sat"](1.0 if d.get("saturated") else 0.0)
        st = d.get("state")
        app["law"](1.0 if st in LAW_STATES else 0.0)
        if st != (changes[-1][2] if changes else None):
            changes.append((d["t"], changes[-1][2] if changes else None, st))
    log.check_ours()
    log.check_recovered()
    out = cols.arrays()
    if not out["t"].size:
        raise LogError(f"{path}: no /rtctl/tick records to plot")
    # ticks without the law (waiting, stopping, stopped) carry zeros: not drawn (no line back to
    # the origin), their time marked instead
    idle = out["law"] == 0.0
    for k in _LAW_ONLY:
        out[k] = np.where(idle, NAN, out[k])
    out["changes"] = changes
    out["truth_t"] = np.frombuffer(truth_t) if len(truth_t) else np.zeros(0)
    out.update({f"truth_{k}": v for k, v in truth.arrays().items()})
    meta = log.rtctl_meta()
    out["geometry"] = {k: float(meta.get(k, v)) for k, v in ATRV2.items()}
    terrain = log.attachment("terrain.json")
    out["terrain"] = json.loads(terrain) if terrain else None
    out["title"] = f"{Path(path).name}  {meta.get('source', '')} {meta.get('scenario', '')}".strip()
    out["plant_robot"] = _plant_robot(meta) if out["truth_t"].size else None
    return out


def _plant_robot(meta: dict) -> dict | None:
    """The metadata's ``plant_robot`` (a JSON string), or None."""
    try:
        robot = json.loads(meta["plant_robot"])
    except (KeyError, TypeError, ValueError):
        return None
    return robot if isinstance(robot, dict) else None


def load_truth(path: str) -> dict:
    """The plant's true values from a log written where the plant ran (``rtctl sim --log``,
    ``firmware-sim --log``): the soil's mu and f_r under G from /sim/truth, the plant robot's m
    and I from the metadata's ``plant_robot``. A controller's own log (``rtctl run``) has no
    /sim/truth, and its ``plant_robot`` is only what its scenario said: no truth there."""
    log = open_log(path)
    t, cols = array("d"), Columns(("mu", "f_r"))
    for _, _, data in log.messages(["/sim/truth"]):
        d = loads(data)
        t.append(d["t"])
        for a, k in zip(cols.append, ("mu", "f_r")):
            a(_get(d, (k,)))
    log.check_ours()
    if not len(t):
        raise LogError(f"{path}: no /sim/truth records (a simulator's log carries the plant's truth)")
    out = {f"truth_{k}": v for k, v in cols.arrays().items()}
    out["truth_t"] = np.frombuffer(t)
    out["plant_robot"] = _plant_robot(log.rtctl_meta())
    return out


def _dec(d: dict, *keys):
    n = d["t"].size
    step = max(1, math.ceil(n / MAX_POINTS))
    return [d[k][::step] for k in keys]


def _figure():
    from matplotlib.figure import Figure
    return Figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")


def mark_changes(d: dict, *axes) -> None:
    """A vertical line at each state change: red into FAULT, grey otherwise, named once."""
    for t, _, to in d.get("changes", ())[1:]:
        for i, ax in enumerate(axes):
            ax.axvline(t, color="r" if to == "FAULT" else "0.5", ls="--", lw=0.8)
            if i == 0:
                ax.annotate(to, (t, 1.0), xycoords=("data", "axes fraction"), fontsize="x-small",
                            rotation=90, va="top", ha="right", color="r" if to == "FAULT" else "0.3")


def fig6(d: dict):
    """Position and velocity errors of D vs time (paper fig. 6): 2 axes."""
    fig = _figure()
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t, ex, ey, pos, evx, evy = _dec(d, "t", "ex", "ey", "pos", "evx", "evy")
    ax1.plot(t, ex, label="$e_x$")
    ax1.plot(t, ey, label="$e_y$")
    ax1.plot(t, pos, "k", lw=0.8, label="$|e|$")
    ax1.set_ylabel("position error [m]")
    ax2.plot(t, evx, label=r"$\dot e_x$")
    ax2.plot(t, evy, label=r"$\dot e_y$")
    ax2.set_ylabel("velocity error [m/s]")
    ax2.set_xlabel("t [s]")
    mark_changes(d, ax1, ax2)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    fig.suptitle(f"Tracking errors of point D - {d['title']}")
    return fig


def fig7(d: dict):
    """Acceleration error and torques (paper fig. 7): 3 axes (acceleration error, side torques
    before saturation, motor torques after saturation)."""
    fig = _figure()
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    t, eax, eay, tl, tr, *m = _dec(d, "t", "eax", "eay", "tl", "tr", "m0", "m1", "m2", "m3")
    ax1.plot(t, eax, label=r"$\ddot e_x$")
    ax1.plot(t, eay, label=r"$\ddot e_y$")
    ax1.set_ylabel("acc. error [m/s$^2$]")
    ax2.plot(t, tl, label=r"$\tau_L$ (raw)")
    ax2.plot(t, tr, label=r"$\tau_R$ (raw)")
    ax2.axhline(2 * TAU_MAX, color="r", ls=":", lw=0.8)
    ax2.axhline(-2 * TAU_MAX, color="r", ls=":", lw=0.8)
    ax2.set_ylabel("side torque [N m]")
    for mi, name in zip(m, MOTORS):
        ax3.plot(t, mi, lw=0.8, label=name)
    ax3.axhline(TAU_MAX, color="r", ls=":", lw=0.8)
    ax3.axhline(-TAU_MAX, color="r", ls=":", lw=0.8)
    ax3.set_ylabel("motor torque [N m]")
    ax3.set_xlabel("t [s]")
    mark_changes(d, ax1, ax2, ax3)
    for ax in (ax1, ax2, ax3):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", ncol=2, fontsize="small")
    sat = float(np.mean(d["sat"])) * 100
    fig.suptitle(f"Acceleration error and torques ({sat:.1f} % of ticks saturated) - {d['title']}")
    return fig


def outline(X: float, Y: float, theta: float, a: float, b: float, t: float) -> np.ndarray:
    """Closed polygon (5 x 2) of the robot footprint: a ahead of G, b behind, t to each side."""
    body = np.array([[a, t], [a, -t], [-b, -t], [-b, t], [a, t]])
    c, s = math.cos(theta), math.sin(theta)
    return body @ np.array([[c, s], [-s, c]]) + (X, Y)


def fig8(d: dict, strobe: float | None = None):
    """Path of D and the reference over the terrain (paper fig. 8): 1 axes, plus a colour bar
    axes when the terrain is a grid."""
    fig = _figure()
    ax = fig.subplots()
    terrain = d.get("terrain")
    if terrain and terrain.get("kind") == "grid":
        x, y, mu = np.asarray(terrain["x"]), np.asarray(terrain["y"]), np.asarray(terrain["mu"])
        im = ax.pcolormesh(x, y, mu, cmap="Greys", shading="nearest", alpha=0.6)
        fig.colorbar(im, ax=ax, label=r"lateral friction $\mu$")
    elif terrain:
        ax.text(0.01, 0.01, f"constant soil: mu = {terrain.get('mu')}, f_r = {terrain.get('f_r')}",
                transform=ax.transAxes, fontsize="small")
    t, rx, ry, ex, ey = _dec(d, "t", "rx", "ry", "ex", "ey")
    ax.plot(rx, ry, "b--", lw=1.2, label="reference $z_d$")
    ax.plot(rx - ex, ry - ey, "k", lw=1.0, label="point D (estimate)")
    if d["truth_t"].size:
        ax.plot(d["truth_zx"], d["truth_zy"], "g", lw=0.8, label="point D (truth)")
    g = d["geometry"]
    tt, X, Y, th = d["t"], d["X"], d["Y"], d["theta"]
    span = float(tt[-1] - tt[0]) if tt.size > 1 else 0.0
    strobe = strobe or max(1.0, round(span / 12.0))
    marks = np.arange(tt[0], tt[-1] + 1e-9, strobe) if span > 0 else tt[:1]
    for i in np.searchsorted(tt, marks):
        i = min(int(i), tt.size - 1)
        if np.isfinite(X[i]) and np.isfinite(Y[i]) and np.isfinite(th[i]):
            p = outline(X[i], Y[i], th[i], g["robot_a"], g["robot_b"], g["robot_t"])
            ax.plot(p[:, 0], p[:, 1], color="tab:orange", lw=0.9)
            ax.plot([X[i]], [Y[i]], ".", color="tab:orange", ms=3)
    ax.plot([], [], color="tab:orange", label=f"robot every {strobe:g} s")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(f"Path of D over the terrain - {d['title']}")
    return fig


def fig_timing(d: dict):
    """Histograms of wake lateness and compute time (one axes per quantity present), or None."""
    series = [(k, d[k][np.isfinite(d[k])] * 1e6) for k in ("wake", "compute")]
    series = [(k, v) for k, v in series if v.size]
    if not series:
        return None
    fig = _figure()
    axes = np.atleast_1d(fig.subplots(len(series), 1))
    for ax, (k, v) in zip(axes, series):
        p50, p99, p999 = np.percentile(v, [50, 99, 99.9])
        ax.hist(v, bins=200, color="tab:blue", log=True)
        ax.set_ylim(bottom=0.5)
        for q, ls in ((p50, "-"), (p99, "--"), (p999, ":")):
            ax.axvline(q, color="k", ls=ls, lw=0.8)
        name = "wake lateness" if k == "wake" else "compute time"
        ax.set_title(f"{name}: p50 {p50:.0f} us, p99 {p99:.0f} us, p99.9 {p999:.0f} us, max {v.max():.0f} us",
                     fontsize="medium")
        ax.set_xlabel(f"{name} [us]")
        ax.set_ylabel("ticks")
    fig.suptitle(f"Loop timing - {d['title']}")
    return fig


def fig_adaptation(d: dict, truth: dict | None = None):
    """The adapted m, I, mu, f_r vs time (4 axes), each with the plant's true value where it is
    known (``truth``: :func:`load_truth` of another log, else the log's own truth); None when
    the ticks carry no estimates (the paper variant, adaptation off)."""
    if not any(np.isfinite(d[k]).any() for k, _, _ in ADAPTED):
        return None
    truth = truth or d
    fig = _figure()
    axes = fig.subplots(2, 2, sharex=True).ravel()
    t = _dec(d, "t")[0]
    robot = truth.get("plant_robot") or {}
    tt = truth.get("truth_t", np.zeros(0))
    if tt.size:   # the plant reports mu = f_r = 0 until its first step (the first record): not a soil
        soil = (truth["truth_mu"] != 0) | (truth["truth_f_r"] != 0)
        truth = {**truth, "truth_mu": truth["truth_mu"][soil], "truth_f_r": truth["truth_f_r"][soil]}
        tt = tt[soil]
    step = max(1, math.ceil(tt.size / MAX_POINTS))
    for ax, (col, name, label) in zip(axes, ADAPTED):
        ax.plot(t, _dec(d, col)[0], lw=1.0, label="estimate")
        if name in ("m", "I") and isinstance(robot.get(name), (int, float)):
            ax.axhline(float(robot[name]), color="k", ls="--", lw=1.0, label=f"plant {name} = {robot[name]:g}")
        elif name in ("mu", "f_r") and tt.size and np.isfinite(truth[f"truth_{name}"]).any():
            ax.plot(tt[::step], truth[f"truth_{name}"][::step], "k--", lw=0.8, label="soil under G (truth)")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    for ax in axes[2:]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"Adapted robot and soil parameters - {d['title']}")
    return fig


def plot(path: str, outdir: str, strobe: float | None = None, truth: str | None = None) -> list[tuple[str, object]]:
    """Write the PNGs; returns ``[(png path, Figure)]``. ``truth``: a simulator's log with the
    plant's truth for the adaptation figure (the log's own truth otherwise)."""
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise CommandError(f"-o {outdir}: exists and is not a directory (plot writes PNG files into a directory)")
    try:
        importlib.import_module("matplotlib")     # before any work: the one thing plot needs
    except ImportError:
        raise CommandError("plot needs matplotlib, which is not installed here: "
                           "pip install 'rtctl[plots]' (or pip install matplotlib)") from None
    d = load(path)
    tr = load_truth(truth) if truth else None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CommandError(f"cannot make {outdir}: {e.strerror or e}") from None
    figs = [("fig6_errors", fig6(d)), ("fig7_acceleration_torque", fig7(d)), ("fig8_path", fig8(d, strobe)),
            ("timing", fig_timing(d)), ("adaptation", fig_adaptation(d, tr))]
    written = []
    for name, fig in figs:
        if fig is None:
            continue
        p = out / f"{name}.png"
        fh, tmp = replacing(str(p), binary=True)
        ok = False
        try:
            fig.savefig(fh, dpi=DPI, format="png")
            ok = True
        finally:
            finish_replacing(fh, tmp, str(p), ok)
        written.append((str(p), fig))
    return written
