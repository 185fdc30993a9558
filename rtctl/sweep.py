"""Parameter sweeps: one scenario, many overrides, run in parallel, aggregated into tables and heatmaps.

A sweep spec (YAML) names a base scenario and ``axes`` (scenario keys and their values). Every point
is a list of ``--set``-style overrides, so a point runs exactly like ``rtctl sim BASE --set ...`` and
can be reproduced by hand. Points run on a local process pool or a Dask cluster through the same
``concurrent.futures`` interface; results are ordered by point index, so both give identical tables.
"""
from __future__ import annotations

import concurrent.futures as cf
import csv
import itertools
import json
import math
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal

import yaml

from .configio import ConfigError, FieldError, Sources, build_dataclass, error, load_yaml
from .sim import SUMMARY_KEYS

# Convenience axes: one name in the spec, several scenario keys (set to the same value).
CONVENIENCE = {
    "delay_s": ("sensors.estimates.delay_s",),
    "noise_peak_m": ("sensors.estimates.X.peak", "sensors.estimates.Y.peak"),
    "noise_sigma_m": ("sensors.estimates.X.sigma", "sensors.estimates.Y.sigma"),
    "soil_scale": ("terrain.scale_mu", "terrain.scale_f_r"),
    "variant": ("controller.variant",),
    "seed": ("sensors.seed",),
    "rate_hz": ("controller.rate_hz",),
    "trajectory": ("trajectory",),      # a trajectory YAML (relative to the spec) replaces the section
}
# What the convenience axes accept; dotted keys accept anything and let the scenario check it.
_KIND = {"delay_s": "number", "noise_peak_m": "number", "noise_sigma_m": "number", "soil_scale": "number",
         "rate_hz": "number", "seed": "integer", "variant": "string", "trajectory": "string"}
NUMERIC = ("rms_error_m", "max_error_m", "final_error_m", "peak_motor_torque_nm", "saturation_fraction",
           "off_terrain_s", "torque_step_rms_nm")
SUMMARY = SUMMARY_KEYS
_DOTTED = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
LABELS = {"delay_s": "delay (s)", "noise_peak_m": "peak noise (m)", "noise_sigma_m": "noise sigma (m)",
          "soil_scale": "soil scale", "rms_error_m": "RMS (m)", "max_error_m": "max (m)"}


@dataclass(frozen=True)
class HeatmapSpec:
    x: str
    y: str
    value: str = "rms_error_m"
    by: str | None = None            # one map (and one table column group) per value of this axis


@dataclass(frozen=True)
class SpecFile:
    """The spec YAML as written; :func:`load_sweep` turns it into a :class:`Sweep`."""

    scenario: str                    # base scenario, relative to the spec file
    axes: dict
    name: str = ""
    mode: Literal["grid", "random"] = "grid"
    samples: int = 0                 # random: number of points
    seed: int = 0                    # random: sampling seed (not the sensors' seed: use the `seed` axis)
    set: dict = field(default_factory=dict)
    heatmap: HeatmapSpec | None = None

    def check(self) -> None:
        if self.mode == "random" and self.samples <= 0:
            raise FieldError("samples", self.samples, "a positive number of points (mode: random)")
        if self.mode == "grid" and self.samples:
            raise FieldError("samples", self.samples, "no samples with mode: grid (every combination runs)")
        if not self.axes:
            raise FieldError("axes", self.axes, "a mapping of at least one scenario key to its values")


@dataclass(frozen=True)
class Axis:
    name: str                        # as written in the spec: a convenience name or a dotted key
    keys: tuple[str, ...]            # the scenario keys it sets
    values: tuple = ()               # grid values, or random choices
    low: float | None = None         # random: uniform in [low, high] (integers if both are)
    high: float | None = None


@dataclass(frozen=True)
class Point:
    index: int
    values: tuple[tuple[str, Any], ...]   # (axis name, value)
    overrides: tuple[str, ...]            # fixed overrides, then the axes'


@dataclass(frozen=True)
class Sweep:
    name: str
    path: str                        # the spec file
    scenario: str                    # absolute path of the base scenario (workers may run elsewhere)
    mode: str
    samples: int
    seed: int
    axes: tuple[Axis, ...]
    fixed: tuple[str, ...]           # overrides for every point (spec `set:`, then --set)
    heatmap: HeatmapSpec | None

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)


def _yaml(value: Any) -> str:
    """An override value that load_scenario parses back to ``value`` (PyYAML needs 1.0e-05, not 1e-05)."""
    return yaml.safe_dump(value, default_flow_style=True, width=10 ** 9, sort_keys=False).removesuffix("\n...\n").strip()


def _overrides(keys: tuple[str, ...], name: str, value: Any, base: Path, sources: Sources, where: str) -> list[str]:
    if name == "trajectory":
        data = load_yaml(base / value)
        if not isinstance(data, dict):
            raise error(sources, where, value, "the path of a trajectory YAML (a mapping), relative to the spec file")
        value = data
    return [f"{k}={_yaml(value)}" for k in keys]


def _keys(name: str, sources: Sources, where: str) -> tuple[str, ...]:
    if name in CONVENIENCE:
        return CONVENIENCE[name]
    if not _DOTTED.match(name):
        raise error(sources, where, name, "a dotted scenario key such as sensors.estimates.delay_s, or one of "
                    + ", ".join(CONVENIENCE))
    return (name,)


def _check_value(name: str, value: Any, sources: Sources, where: str) -> None:
    kind = _KIND.get(name)
    ok = {"number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0,
          "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
          "string": lambda v: isinstance(v, str) and v != ""}
    if kind and not ok[kind](value):
        raise error(sources, where, value, {"number": "a non-negative number", "integer": "an integer",
                                            "string": "a non-empty string"}[kind] + f" ({name})")
    if isinstance(value, dict) or (isinstance(value, list) and any(isinstance(v, (list, dict)) for v in value)):
        raise error(sources, where, value, "a scalar or a flat list (one value of the scenario key)")


def _axis(name: Any, raw: Any, mode: str, sources: Sources) -> Axis:
    where = f"axes.{name}"
    if not isinstance(name, str):
        raise error(sources, "axes", name, "scenario keys as strings")
    keys = _keys(name, sources, where)
    if isinstance(raw, list):
        if not raw:
            raise error(sources, where, raw, "a non-empty list of values")
        for i, v in enumerate(raw):
            _check_value(name, v, sources, f"{where}[{i}]")
        if len({_yaml(v) for v in raw}) != len(raw):
            raise error(sources, where, raw, "distinct values (a repeated value runs the same points twice)")
        return Axis(name, keys, tuple(raw))
    if mode == "random" and isinstance(raw, dict):
        if set(raw) != {"min", "max"}:
            bad = next(iter(set(raw) - {"min", "max"}), "min" if "min" not in raw else "max")
            raise error(sources, f"{where}.{bad}", raw.get(bad, "<missing>"), "a range {min, max} and nothing else")
        for k in ("min", "max"):
            _check_value(name, raw[k], sources, f"{where}.{k}")
            if isinstance(raw[k], bool) or not isinstance(raw[k], (int, float)):
                raise error(sources, f"{where}.{k}", raw[k], "a number")
        if not raw["min"] <= raw["max"]:
            raise error(sources, f"{where}.max", raw["max"], f"a number >= min = {raw['min']}")
        return Axis(name, keys, low=raw["min"], high=raw["max"])
    expected = "a list of values" if mode == "grid" else "a list of values to choose from or a range {min, max}"
    raise error(sources, where, raw, expected)


def load_sweep(path: str | Path, extra: list[str] | tuple[str, ...] = ()) -> Sweep:
    """Read and check a spec; ``extra`` are command-line ``KEY=VALUE`` overrides for every point."""
    path = Path(path)
    sources = Sources(str(path))
    data = load_yaml(path)
    spec = build_dataclass(SpecFile, data, "", sources)
    base = path.parent
    scenario = (base / spec.scenario).resolve()
    if not scenario.is_file() and not Path(spec.scenario).is_absolute():   # a shipped scenario by name
        from .resources import scenario_file
        scenario = scenario_file(str(Path(spec.scenario).with_suffix(""))) or scenario_file(Path(spec.scenario).stem) or scenario
    if not scenario.is_file():
        raise error(sources, "scenario", spec.scenario, f"the path of a scenario YAML relative to the spec file ({scenario} "
                    f"does not exist), or a shipped scenario's name (rtctl scenarios lists them)")
    axes = tuple(_axis(name, raw, spec.mode, sources) for name, raw in spec.axes.items())
    owner: dict[str, str] = {}
    for a in axes:
        for k in a.keys:
            if k in owner:
                raise error(sources, f"axes.{a.name}", k, f"an axis of its own (axes.{owner[k]} sets {k} too)")
            owner[k] = a.name
    fixed: list[str] = []
    for name, value in spec.set.items():
        keys = _keys(str(name), sources, f"set.{name}")
        for k in keys:
            if k in owner:
                raise error(sources, f"set.{name}", value, f"a key that is not an axis (axes.{owner[k]} sets {k})")
        fixed += _overrides(keys, name, value, base, sources, f"set.{name}")
    for assignment in extra:
        k = assignment.split("=", 1)[0].strip()
        if k in owner:
            raise ConfigError(f"--set {assignment}: {k} is an axis of the sweep (axes.{owner[k]})")
        fixed.append(assignment)
    hm = spec.heatmap
    if hm is not None:
        names = [a.name for a in axes]
        for k in ("x", "y", "by"):
            v = getattr(hm, k)
            if v is not None and v not in names:
                raise error(sources, f"heatmap.{k}", v, "the name of an axis (" + ", ".join(names) + ")")
        if hm.x == hm.y or hm.by in (hm.x, hm.y):
            raise error(sources, "heatmap", {"x": hm.x, "y": hm.y, "by": hm.by}, "three different axes")
        if hm.value not in NUMERIC:
            raise error(sources, "heatmap.value", hm.value, "a summary field: " + ", ".join(NUMERIC))
        if hm.by is not None and next(a for a in axes if a.name == hm.by).low is not None:
            raise error(sources, "heatmap.by", hm.by, "an axis with a list of values (not a range)")
    return Sweep(spec.name or path.stem, str(path), str(scenario), spec.mode, spec.samples, spec.seed,
                 axes, tuple(fixed), hm)


def points(sweep: Sweep) -> list[Point]:
    """Every point: the grid's product (last axis fastest), or ``samples`` draws seeded by ``seed``."""
    base, sources = Path(sweep.path).parent, Sources(sweep.path)
    if sweep.mode == "grid":
        combos = list(itertools.product(*(a.values for a in sweep.axes)))
    else:
        import numpy as np
        rng = np.random.default_rng(sweep.seed)
        combos = []
        for _ in range(sweep.samples):
            row = []
            for a in sweep.axes:
                if a.low is None:
                    row.append(a.values[int(rng.integers(len(a.values)))])
                elif isinstance(a.low, int) and isinstance(a.high, int):
                    row.append(int(rng.integers(a.low, a.high + 1)))
                else:
                    row.append(float(rng.uniform(a.low, a.high)))
            combos.append(tuple(row))
    cache: dict[tuple[str, str], list[str]] = {}   # trajectory files are read once
    out = []
    for i, combo in enumerate(combos):
        ov = list(sweep.fixed)
        for a, v in zip(sweep.axes, combo):
            key = (a.name, _yaml(v))
            if key not in cache:
                cache[key] = _overrides(a.keys, a.name, v, base, sources, f"axes.{a.name}")
            ov += cache[key]
        out.append(Point(i, tuple((a.name, v) for a, v in zip(sweep.axes, combo)), tuple(ov)))
    return out


def preflight(sweep: Sweep) -> tuple[str, ...]:
    """Load the base (with ``set:``) and then each axis value on it, in this process, before any run:
    a typo in a key or a refused value is a spec error naming the axis, not 120 failed runs.
    (Random ranges are checked at both ends.) Returns the base scenario's warnings."""
    from .config import load_scenario
    try:
        first = load_scenario(sweep.scenario, sweep.fixed)
    except ConfigError as exc:
        raise ConfigError(f"{sweep.path}: scenario/set: the base scenario with the fixed overrides is refused: {exc}") from None
    base, sources = Path(sweep.path).parent, Sources(sweep.path)
    for a in sweep.axes:
        for value in (a.values if a.low is None else (a.low, a.high)):
            ov = _overrides(a.keys, a.name, value, base, sources, f"axes.{a.name}")
            try:
                load_scenario(sweep.scenario, (*sweep.fixed, *ov))
            except ConfigError as exc:
                raise ConfigError(f"{sweep.path}: axes.{a.name}: {value!r}: the scenario refuses this value: {exc}") from None
    return first.warnings


def run_point(job: tuple[int, str, tuple[str, ...]]) -> dict:
    """One point, in a worker process: load_scenario + simulate. Errors are returned, not raised,
    so that one bad point does not lose the sweep (and Dask need not pickle the exception)."""
    index, scenario, overrides = job
    from .config import load_scenario
    from .sim import simulate
    t0 = time.perf_counter()
    try:
        summary, err = simulate(load_scenario(scenario, overrides)).summary(), None
    except Exception as exc:   # noqa: BLE001 -- reported per point
        summary, err = {}, f"{type(exc).__name__}: {exc}"
    return {"index": index, **summary, "error": err, "wall_s": round(time.perf_counter() - t0, 3)}


def execute(sweep: Sweep, pts: list[Point], workers: int | None = None, scheduler: str | None = None,
            progress: Callable[[int], None] = lambda done: None) -> list[dict]:
    """Run every point on a local process pool, or on the Dask cluster at ``scheduler``; rows by index."""
    jobs = [(p.index, sweep.scenario, p.overrides) for p in pts]
    results: list[dict] = []
    progress(0)
    if scheduler:
        from distributed import Client
        with Client(scheduler, timeout="10s") as client, client.get_executor(pure=False) as pool:
            results = _collect(pool, jobs, progress)
    elif (workers or os.cpu_count() or 1) == 1:
        for job in jobs:
            results.append(run_point(job))
            progress(len(results))
    else:
        with cf.ProcessPoolExecutor(max_workers=workers or os.cpu_count()) as pool:
            results = _collect(pool, jobs, progress)
    by_index = {r["index"]: r for r in results}
    # an axis named like a summary field (rate_hz, duration_s) keeps the value as written in the spec
    return [{"index": p.index, **dict(p.values),
             **{k: v for k, v in by_index[p.index].items() if k != "index" and k not in dict(p.values)}} for p in pts]


def _collect(pool: cf.Executor, jobs: list, progress) -> list[dict]:
    futures = [pool.submit(run_point, job) for job in jobs]
    out = []
    try:
        for f in cf.as_completed(futures):
            out.append(f.result())
            progress(len(out))
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    return out


def comparable(rows: list[dict]) -> list[dict]:
    """Rows without wall times: what must match between runs (local, Dask, or repeated)."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


# -- aggregation and outputs ---------------------------------------------------------------------

def _order(values):
    seen = []
    for v in values:
        if v not in seen:
            seen.append(v)
    return seen


def aggregate(rows: list[dict], hm: HeatmapSpec) -> list[dict]:
    """One group per (by, x, y) over the other axes (seeds...): mean value and worst max_error_m
    of the runs that did not diverge, and how many diverged or failed."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r.get(hm.by) if hm.by else None, r[hm.x], r[hm.y]), []).append(r)
    out = []
    for (b, x, y), rs in groups.items():
        ok = [r for r in rs if not r["error"] and not r["diverged"]]
        out.append({"by": b, "x": x, "y": y, "n": len(rs),
                    "diverged": sum(1 for r in rs if not r["error"] and r["diverged"]),
                    "failed": sum(1 for r in rs if r["error"]),
                    "mean": sum(r[hm.value] for r in ok) / len(ok) if ok else None,
                    "worst_max_error_m": max(r["max_error_m"] for r in ok) if ok else None})
    return out


def _num(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def _cell(g: dict | None, key: str) -> str:
    if g is None:
        return ""
    bad = g["diverged"] + g["failed"]
    if g[key] is None:
        return "diverged" if g["diverged"] else "failed"
    return _num(g[key]) + (f" ({bad}/{g['n']} div)" if bad else "")


def markdown_table(rows: list[dict], hm: HeatmapSpec | None, axis_names: tuple[str, ...] = ()) -> str:
    """The README table: a row per (x, y), each ``by`` value's mean value and worst max side by side.
    Without a heatmap spec: one row per point."""
    if hm is None:
        cols = [*axis_names, "rms_error_m", "max_error_m", "diverged"]
        lines = ["| " + " | ".join(["index", *cols]) + " |", "|" + "---:|" * (len(cols) + 1)]
        lines += ["| " + " | ".join(_num(r.get(c)) for c in ["index", *cols]) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    groups = aggregate(rows, hm)
    bys = _order(g["by"] for g in groups)
    cells = {(g["by"], g["x"], g["y"]): g for g in groups}
    head = [LABELS.get(hm.x, hm.x), LABELS.get(hm.y, hm.y)]
    for b in bys:
        prefix = f"{b} " if b is not None else ""
        head += [prefix + LABELS.get(hm.value, hm.value), prefix + "max (m)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for x, y in _order((g["x"], g["y"]) for g in groups):
        row = [_num(x), _num(y)]
        for b in bys:
            g = cells.get((b, x, y))
            row += [_cell(g, "mean"), _cell(g, "worst_max_error_m")]
        lines.append("| " + " | ".join(row) + " |")
    n = max(g["n"] for g in groups)
    lines.append("")
    lines.append(f"{n} run(s) per cell: mean {hm.value} and worst max_error_m of the runs that did not diverge; "
                 "(k/n div): k of n runs diverged.")
    return "\n".join(lines) + "\n"


FIGSIZE, DPI = (6.4, 4.8), 100     # 640 x 480 px: fixed (no bbox_inches="tight") so the size is known


def heatmaps(rows: list[dict], hm: HeatmapSpec, out: Path, title: str, grid: bool = True) -> list[Path]:
    """One PNG per ``by`` value on a shared log colour scale (so variants compare by colour):
    grid sweeps as annotated cells, diverged runs marked; random sweeps as scatter plots."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize
    groups = aggregate(rows, hm)
    finite = [g["mean"] for g in groups if g["mean"] is not None]
    norm = (LogNorm(min(finite), max(finite)) if finite and min(finite) > 0 and max(finite) > min(finite)
            else Normalize(min(finite, default=0), max(finite, default=1)))
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.6")
    xs, ys = _order(g["x"] for g in groups), _order(g["y"] for g in groups)
    files = []
    for b in _order(g["by"] for g in groups):
        mine = [g for g in groups if g["by"] == b]
        fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
        if grid:
            import numpy as np
            z = np.full((len(ys), len(xs)), np.nan)
            for g in mine:
                i, j = ys.index(g["y"]), xs.index(g["x"])
                z[i, j] = g["mean"] if g["mean"] is not None else np.nan
                bad = g["diverged"] + g["failed"]
                text = (_num(g["mean"]) if g["mean"] is not None else "div") + (f"\n{bad}/{g['n']} div" if bad and g["mean"] is not None else "")
                ax.text(j, i, text, ha="center", va="center", fontsize=8,
                        color="w" if g["mean"] is None or norm(g["mean"]) < 0.5 else "k")
                if bad:
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=2, hatch="//"))
            im = ax.imshow(np.ma.masked_invalid(z), origin="lower", aspect="auto", cmap=cmap, norm=norm)
            ax.set_xticks(range(len(xs)), [_num(v) for v in xs])
            ax.set_yticks(range(len(ys)), [_num(v) for v in ys])
        else:
            ok = [g for g in mine if g["mean"] is not None]
            im = ax.scatter([g["x"] for g in ok], [g["y"] for g in ok], c=[g["mean"] for g in ok], cmap=cmap, norm=norm)
            bad = [g for g in mine if g["mean"] is None]
            ax.scatter([g["x"] for g in bad], [g["y"] for g in bad], marker="x", c="red", label="diverged")
            if bad:
                ax.legend()
        fig.colorbar(im, ax=ax, label=f"mean {hm.value}")
        ax.set_xlabel(LABELS.get(hm.x, hm.x))
        ax.set_ylabel(LABELS.get(hm.y, hm.y))
        ax.set_title(f"{title}: mean {hm.value}" + (f" ({hm.by} = {b})" if hm.by else ""))
        path = out / (f"heatmap-{_slug(b)}.png" if hm.by else "heatmap.png")
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        files.append(path)
    return files


def _slug(v) -> str:
    return re.sub(r"[^\w.-]+", "_", str(v)).strip("_") or "none"


def _json_value(v):
    return None if isinstance(v, float) and math.isnan(v) else v   # inf stays (Infinity), as in `rtctl sim --json`


def columns(sweep: Sweep) -> list[str]:
    return ["index", *sweep.axis_names, *(k for k in SUMMARY if k not in sweep.axis_names), "error", "wall_s"]


def write_outputs(sweep: Sweep, rows: list[dict], out: Path, wall_s: float, plots: bool = True) -> dict:
    """results.csv, results.json, table.md and the heatmaps in ``out``; returns the JSON summary."""
    out.mkdir(parents=True, exist_ok=True)
    cols = columns(sweep)
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else json.dumps(r[c]) if isinstance(r.get(c), list) else
                        repr(r[c]) if isinstance(r.get(c), float) else r[c] for c in cols])
    doc = {"name": sweep.name, "spec": sweep.path, "scenario": sweep.scenario, "mode": sweep.mode,
           "axes": {a.name: list(a.keys) for a in sweep.axes}, "fixed": list(sweep.fixed),
           "heatmap": None if sweep.heatmap is None else vars(sweep.heatmap), "wall_s": round(wall_s, 2),
           "rows": [{c: _json_value(r.get(c)) for c in cols} for r in rows]}
    (out / "results.json").write_text(json.dumps(doc, indent=1, allow_nan=True) + "\n")
    table = markdown_table(rows, sweep.heatmap, sweep.axis_names)
    (out / "table.md").write_text(table)
    files = [out / "results.csv", out / "results.json", out / "table.md"]
    warnings = []
    if plots and sweep.heatmap is not None:
        try:
            files += heatmaps(rows, sweep.heatmap, out, sweep.name, grid=sweep.mode == "grid")
        except ImportError:
            warnings.append("matplotlib is not installed: no heatmaps (pip install 'rtctl[sweep]')")
    summary = {"name": sweep.name, "out": str(out), "points": len(rows), "warnings": warnings,
               "diverged": sum(1 for r in rows if r.get("diverged")), "failed": sum(1 for r in rows if r["error"]),
               "wall_s": round(wall_s, 2), "files": [str(p) for p in files]}
    if sweep.heatmap is not None:
        summary["cells"] = aggregate(rows, sweep.heatmap)
    return summary
