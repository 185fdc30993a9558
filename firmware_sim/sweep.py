"""Parameter sweeps: one scenario, many overrides, run in parallel, aggregated into tables and heatmaps.

A sweep spec (YAML) names a base scenario (or a ``scenario`` axis choosing it per point) and ``axes``
(scenario keys and their values). Every point is a base scenario and a list of ``--set``-style
overrides, so a point runs exactly like ``rtctl sim BASE --set ...`` and can be reproduced by hand
(results.json keeps each point's scenario_file and overrides). Scale axes (``plant_mass_scale``...)
set a key to the scale times a value of the point's base scenario; the value set is recorded. In
random mode, ``cross:`` axes run every draw once per value (paired comparison: both variants at the
same sampled point) and ``cycle:`` axes give draw i the (i mod n)-th of their n combinations (balanced). Points run on a local process pool or a Dask cluster through the same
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

from rtctl.cli.common import json_ready
from rtctl.configio import ConfigError, FieldError, Sources, build_dataclass, error, load_yaml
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
    "scenario": (),                     # the point's base scenario: a shipped name or a path relative to the spec
}
# Scale axes: the key set, and the key of the point's base scenario (with the fixed overrides) it scales.
SCALES = {
    "plant_mass_scale": ("plant.robot.m", "robot.m"),
    "plant_inertia_scale": ("plant.robot.I", "robot.I"),
    "mu_hat_scale": ("controller.mu_hat", "controller.mu_hat"),
    "f_r_hat_scale": ("controller.f_r_hat", "controller.f_r_hat"),
}
CONVENIENCE.update({name: (key,) for name, (key, _) in SCALES.items()})
# What the convenience axes accept; dotted keys accept anything and let the scenario check it.
_KIND = {"delay_s": "number", "noise_peak_m": "number", "noise_sigma_m": "number", "soil_scale": "number",
         "rate_hz": "number", "seed": "integer", "variant": "string", "trajectory": "string", "scenario": "string",
         **{name: "number" for name in SCALES}}
NUMERIC = ("rms_error_m", "max_error_m", "final_error_m", "peak_motor_torque_nm", "saturation_fraction",
           "off_terrain_s", "torque_step_rms_nm", "torque_hp_rms_nm")
SUMMARY = SUMMARY_KEYS
_DOTTED = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
LABELS = {"delay_s": "delay (s)", "noise_peak_m": "peak noise (m)", "noise_sigma_m": "noise sigma (m)",
          "soil_scale": "soil scale", "rms_error_m": "RMS (m)", "max_error_m": "max (m)",
          "torque_hp_rms_nm": "torque >0.5 Hz (N m)", "plant_mass_scale": "plant mass / model",
          "plant_inertia_scale": "plant inertia / model", "mu_hat_scale": "mu_hat / truth", "f_r_hat_scale": "f_r_hat / truth"}


@dataclass(frozen=True)
class HeatmapSpec:
    x: str
    y: str
    value: str = "rms_error_m"
    by: str | None = None            # one map (and one table column group) per value of this axis
    bins: tuple[float, ...] = ()     # random mode: the table's bands of x (edges); default 4 equal bands


@dataclass(frozen=True)
class SpecFile:
    """The spec YAML as written; :func:`load_sweep` turns it into a :class:`Sweep`."""

    axes: dict
    scenario: str = ""               # base scenario, relative to the spec file or shipped (or a scenario axis)
    name: str = ""
    mode: Literal["grid", "random"] = "grid"
    samples: int = 0                 # random: number of draws
    seed: int = 0                    # random: sampling seed (not the sensors' seed: use the `seed` axis)
    cross: dict = field(default_factory=dict)   # random: axes every draw runs with each value of
    cycle: dict = field(default_factory=dict)   # random: axes whose combinations draw i takes in turn (i mod n)
    set: dict = field(default_factory=dict)
    heatmap: HeatmapSpec | None = None

    def check(self) -> None:
        for k in ("cross", "cycle"):
            if getattr(self, k) and self.mode != "random":
                raise FieldError(k, getattr(self, k), "no cross/cycle with mode: grid (it crosses every axis already)")
        has_axis = any("scenario" in d for d in (self.axes, self.cross, self.cycle))
        if has_axis and self.scenario:
            raise FieldError("scenario", self.scenario, "no scenario: with a scenario axis (the axis chooses each point's)")
        if not has_axis and not self.scenario:
            raise FieldError("scenario", "<missing>", "the base scenario (a path relative to the spec file or a "
                             "shipped scenario's name), or a scenario axis")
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
    role: str = "axis"               # "axis" (grid / random draw), "cross" or "cycle" (random mode)
    scale_of: str | None = None      # a scale axis: the base scenario's key it multiplies


@dataclass(frozen=True)
class Point:
    index: int
    values: tuple[tuple[str, Any], ...]   # (axis name, value)
    overrides: tuple[str, ...]            # fixed overrides, then the axes'
    scenario: str = ""                    # the point's base scenario (absolute path)
    draw: int | None = None               # random mode: the draw (points of one draw differ in cross axes only)
    derived: tuple[tuple[str, Any], ...] = ()   # scale axes: (key, the value set)


@dataclass(frozen=True)
class Sweep:
    name: str
    path: str                        # the spec file
    scenario: str                    # absolute path of the base scenario ("" with a scenario axis)
    mode: str
    samples: int
    seed: int
    axes: tuple[Axis, ...]
    fixed: tuple[str, ...]           # overrides for every point (spec `set:`, then --set)
    heatmap: HeatmapSpec | None
    scenario_files: tuple[tuple[str, str], ...] = ()   # a scenario axis: (value as written, absolute path)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    @property
    def derived_keys(self) -> tuple[str, ...]:
        return tuple(a.keys[0] for a in self.axes if a.scale_of)

    def scenario_of(self, values: dict) -> str:
        return dict(self.scenario_files)[values["scenario"]] if self.scenario_files else self.scenario


def _yaml(value: Any) -> str:
    """An override value that load_scenario parses back to ``value`` (PyYAML needs 1.0e-05, not 1e-05)."""
    return yaml.safe_dump(value, default_flow_style=True, width=10 ** 9, sort_keys=False).removesuffix("\n...\n").strip()


def _overrides(keys: tuple[str, ...], name: str, value: Any, base: Path, sources: Sources, where: str) -> list[str]:
    if name == "scenario":
        return []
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


def _scenario_path(ref: str, base: Path, sources: Sources, where: str) -> Path:
    """A scenario relative to the spec's folder, else a shipped scenario by name."""
    scenario = (base / ref).resolve()
    if not scenario.is_file() and not Path(ref).is_absolute():   # a shipped scenario by name
        from rtctl.resources import scenario_file
        scenario = scenario_file(str(Path(ref).with_suffix(""))) or scenario_file(Path(ref).stem) or scenario
    if not scenario.is_file():
        raise error(sources, where, ref, f"the path of a scenario YAML relative to the spec file ({scenario} "
                    f"does not exist), or a shipped scenario's name (rtctl scenarios lists them)")
    return scenario


def _axis(name: Any, raw: Any, mode: str, sources: Sources, role: str = "axis") -> Axis:
    section = "axes" if role == "axis" else role
    where = f"{section}.{name}"
    if not isinstance(name, str):
        raise error(sources, section, name, "scenario keys as strings")
    keys = _keys(name, sources, where)
    scale_of = SCALES[name][1] if name in SCALES else None
    if role != "axis" and not isinstance(raw, list):
        raise error(sources, where, raw, f"a list of values (every draw takes {'each' if role == 'cross' else 'one in turn'})")
    if isinstance(raw, list):
        if not raw:
            raise error(sources, where, raw, "a non-empty list of values")
        for i, v in enumerate(raw):
            _check_value(name, v, sources, f"{where}[{i}]")
        if len({_yaml(v) for v in raw}) != len(raw):
            raise error(sources, where, raw, "distinct values (a repeated value runs the same points twice)")
        return Axis(name, keys, tuple(raw), role=role, scale_of=scale_of)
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
        return Axis(name, keys, low=raw["min"], high=raw["max"], scale_of=scale_of)
    expected = "a list of values" if mode == "grid" else "a list of values to choose from or a range {min, max}"
    raise error(sources, where, raw, expected)


def load_sweep(path: str | Path, extra: list[str] | tuple[str, ...] = ()) -> Sweep:
    """Read and check a spec; ``extra`` are command-line ``KEY=VALUE`` overrides for every point."""
    path = Path(path)
    sources = Sources(str(path))
    data = load_yaml(path)
    spec = build_dataclass(SpecFile, data, "", sources)
    base = path.parent
    scenario = str(_scenario_path(spec.scenario, base, sources, "scenario")) if spec.scenario else ""
    axes = tuple(_axis(name, raw, spec.mode, sources, role) for role, d in (("axis", spec.axes), ("cycle", spec.cycle),
                                                                            ("cross", spec.cross)) for name, raw in d.items())
    owner: dict[str, str] = {}
    seen: dict[str, str] = {}
    for a in axes:
        where = "axes" if a.role == "axis" else a.role
        if a.name in seen:
            raise error(sources, f"{where}.{a.name}", a.name, f"an axis named once ({seen[a.name]}.{a.name} too)")
        seen[a.name] = where
        for k in a.keys:
            if k in owner:
                raise error(sources, f"{where}.{a.name}", k, f"an axis of its own ({owner[k]} sets {k} too)")
            owner[k] = f"{where}.{a.name}"
    for a in axes:
        if a.scale_of and a.scale_of in owner and owner[a.scale_of] != f"{'axes' if a.role == 'axis' else a.role}.{a.name}":
            raise error(sources, f"{'axes' if a.role == 'axis' else a.role}.{a.name}", a.scale_of,
                        f"a scale of the base scenario's {a.scale_of}, which {owner[a.scale_of]} sets per point")
    scenario_files: tuple[tuple[str, str], ...] = ()
    sa = next((a for a in axes if a.name == "scenario"), None)
    if sa is not None:
        if sa.low is not None:
            raise error(sources, "axes.scenario", {"min": sa.low, "max": sa.high}, "a list of scenarios")
        where = "axes" if sa.role == "axis" else sa.role
        scenario_files = tuple((v, str(_scenario_path(v, base, sources, f"{where}.scenario[{i}]"))) for i, v in enumerate(sa.values))
    fixed: list[str] = []
    for name, value in spec.set.items():
        keys = _keys(str(name), sources, f"set.{name}")
        if name == "scenario":
            raise error(sources, "set.scenario", value, "a scenario key (the base scenario is the spec's scenario:)")
        for k in keys:
            if k in owner:
                raise error(sources, f"set.{name}", value, f"a key that is not an axis ({owner[k]} sets {k})")
        fixed += _overrides(keys, name, value, base, sources, f"set.{name}")
    for assignment in extra:
        k = assignment.split("=", 1)[0].strip()
        if k in owner:
            raise ConfigError(f"--set {assignment}: {k} is an axis of the sweep ({owner[k]})")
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
        for k in ("x", "y"):
            a = next(a for a in axes if a.name == getattr(hm, k))
            if spec.mode == "random" and a.low is None and not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in a.values):
                raise error(sources, f"heatmap.{k}", a.name, "a numeric axis (a random sweep plots and bands x and y)")
        if hm.bins and (spec.mode != "random" or len(hm.bins) < 2 or list(hm.bins) != sorted(set(hm.bins))):
            raise error(sources, "heatmap.bins", list(hm.bins), "at least two increasing band edges of x (mode: random)")
    return Sweep(spec.name or path.stem, str(path), scenario, spec.mode, spec.samples, spec.seed,
                 axes, tuple(fixed), hm, scenario_files)


def _lookup(obj: Any, key: str) -> Any:
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


class _Bases:
    """Each base scenario with the fixed overrides, loaded once (the scale axes' base values)."""

    def __init__(self, sweep: Sweep):
        self.sweep, self.loaded = sweep, {}

    def scenario(self, path: str):
        if path not in self.loaded:
            from .config import load_scenario
            try:
                self.loaded[path] = load_scenario(path, self.sweep.fixed)
            except ConfigError as exc:
                raise ConfigError(f"{self.sweep.path}: scenario/set: the base scenario {path} with the fixed overrides "
                                  f"is refused: {exc}") from None
        return self.loaded[path]

    def scaled(self, a: Axis, path: str, scale: Any) -> float:
        base = _lookup(self.scenario(path), a.scale_of)
        if isinstance(base, bool) or not isinstance(base, (int, float)):
            raise ConfigError(f"{self.sweep.path}: axes.{a.name}: {a.scale_of} = {base!r} in {path}: expected a number to scale")
        return scale * base


def _combos(sweep: Sweep) -> list[tuple[int | None, tuple]]:
    """(draw, values in axis order): the grid's product (last axis fastest), or ``samples`` draws
    seeded by ``seed``, each with the next cycle combination and then every cross combination."""
    if sweep.mode == "grid":
        return [(None, c) for c in itertools.product(*(a.values for a in sweep.axes))]
    import numpy as np
    rng = np.random.default_rng(sweep.seed)
    drawn = [a for a in sweep.axes if a.role == "axis"]
    cycled = [a for a in sweep.axes if a.role == "cycle"]
    crossed = [a for a in sweep.axes if a.role == "cross"]
    cycle = list(itertools.product(*(a.values for a in cycled)))
    cross = list(itertools.product(*(a.values for a in crossed)))
    out = []
    for j in range(sweep.samples):
        row = {}
        for a in drawn:     # the same draws whatever the cross and cycle axes
            if a.low is None:
                row[a.name] = a.values[int(rng.integers(len(a.values)))]
            elif isinstance(a.low, int) and isinstance(a.high, int):
                row[a.name] = int(rng.integers(a.low, a.high + 1))
            else:
                row[a.name] = float(rng.uniform(a.low, a.high))
        row.update(zip((a.name for a in cycled), cycle[j % len(cycle)]))
        for c in cross:
            row.update(zip((a.name for a in crossed), c))
            out.append((j, tuple(row[a.name] for a in sweep.axes)))
    return out


def points(sweep: Sweep) -> list[Point]:
    """Every point: the grid's product (last axis fastest), or the random draws (see _combos)."""
    base, sources = Path(sweep.path).parent, Sources(sweep.path)
    bases = _Bases(sweep)
    cache: dict[tuple[str, str], list[str]] = {}   # trajectory files are read once
    out = []
    for i, (draw, combo) in enumerate(_combos(sweep)):
        values = dict(zip(sweep.axis_names, combo))
        scenario = sweep.scenario_of(values)
        ov, derived = list(sweep.fixed), []
        for a, v in zip(sweep.axes, combo):
            if a.scale_of:
                value = bases.scaled(a, scenario, v)
                derived.append((a.keys[0], value))
                ov.append(f"{a.keys[0]}={_yaml(value)}")
                continue
            key = (a.name, _yaml(v))
            if key not in cache:
                cache[key] = _overrides(a.keys, a.name, v, base, sources, f"axes.{a.name}")
            ov += cache[key]
        out.append(Point(i, tuple(values.items()), tuple(ov), scenario, draw, tuple(derived)))
    return out


def preflight(sweep: Sweep) -> tuple[str, ...]:
    """Load each base scenario (with ``set:``) and then every axis value on it, in this process,
    before any run: a typo in a key or a refused value is a spec error naming the axis, not 120
    failed runs. Cheaply: per base scenario, load j sets every axis to its j-th value (ranges: both
    ends); only a refused load is retried one axis at a time to name the value. Returns the base
    scenarios' warnings."""
    from .config import load_scenario
    base, sources = Path(sweep.path).parent, Sources(sweep.path)
    bases = _Bases(sweep)
    others = [a for a in sweep.axes if a.name != "scenario"]
    choices = {a.name: (a.values if a.low is None else (a.low, a.high)) for a in others}
    paths = [p for _, p in sweep.scenario_files] or [sweep.scenario]
    warnings: list[str] = []

    def overrides(a: Axis, value, path) -> list[str]:
        if a.scale_of:
            return [f"{a.keys[0]}={_yaml(bases.scaled(a, path, value))}"]
        return _overrides(a.keys, a.name, value, base, sources, f"axes.{a.name}")

    def refused(path, ov) -> str | None:
        try:
            load_scenario(path, (*sweep.fixed, *ov))
        except ConfigError as exc:
            return str(exc)
        return None

    for path in paths:
        first = bases.scenario(path)
        scope = "every point" if len(paths) == 1 else f"the points on {Path(path).stem}"
        warnings += [f"{w} ({scope})" for w in first.warnings]
        for j in range(max((len(c) for c in choices.values()), default=0)):
            column = {a.name: choices[a.name][j % len(choices[a.name])] for a in others}
            if refused(path, [o for a in others for o in overrides(a, column[a.name], path)]) is None:
                continue
            for a in others:
                exc = refused(path, overrides(a, column[a.name], path))
                if exc is not None:
                    where = "axes" if a.role == "axis" else a.role
                    on = f" (on {Path(path).stem})" if len(paths) > 1 else ""
                    raise ConfigError(f"{sweep.path}: {where}.{a.name}: {column[a.name]!r}: the scenario refuses this value{on}: {exc}")
            raise ConfigError(f"{sweep.path}: axes: {column}: the scenario {path} refuses these values together: "
                              f"{refused(path, [o for a in others for o in overrides(a, column[a.name], path)])}")
    return tuple(warnings)


def check_points(sweep: Sweep, pts: list[Point]) -> None:
    """Load every point's scenario with its overrides, as its run would (``--dry-run``: a point
    the run would refuse is a spec error naming it, not a listing that looks fine). A
    ConfigError names the first point refused."""
    from .config import load_scenario
    for p in pts:
        try:
            load_scenario(p.scenario, p.overrides)
        except ConfigError as exc:
            values = ", ".join(f"{k}={v!r}" for k, v in p.values)
            raise ConfigError(f"{sweep.path}: point {p.index} ({values}) is refused: {exc}") from None


def _ignore_sigint() -> None:
    """A local worker's initializer: Ctrl-C (sent to the whole process group) is the parent's to
    handle (it terminates the workers), so no worker prints a KeyboardInterrupt of its own."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _terminate(pool: cf.ProcessPoolExecutor) -> None:
    """Stop a local pool's workers now (an interrupted sweep: the points running are abandoned)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            proc.terminate()
        except (OSError, ValueError):     # already gone
            pass


def run_point(job: tuple[int, str, tuple[str, ...]]) -> dict:
    """One point, in a worker process: load_scenario + simulate. Errors are returned, not raised,
    so that one bad point does not lose the sweep (and Dask need not pickle the exception)."""
    index, scenario, overrides = job
    from .config import load_scenario
    from .sim import simulate
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        summary, err = simulate(load_scenario(scenario, overrides)).summary(), None
    except Exception as exc:   # noqa: BLE001 -- reported per point
        summary, err = {}, f"{type(exc).__name__}: {exc}"
    return {"index": index, **summary, "error": err, "wall_s": round(time.perf_counter() - t0, 3),
            "cpu_s": round(time.process_time() - c0, 3)}


def execute(sweep: Sweep, pts: list[Point], workers: int | None = None, scheduler: str | None = None,
            progress: Callable[[int], None] = lambda done: None) -> list[dict]:
    """Run every point on a local process pool, or on the Dask cluster at ``scheduler``; rows by index."""
    jobs = [(p.index, p.scenario, p.overrides) for p in pts]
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
        pool = cf.ProcessPoolExecutor(max_workers=workers or os.cpu_count(), initializer=_ignore_sigint)
        try:
            results = _collect(pool, jobs, progress)
        except BaseException:       # Ctrl-C: cancel what is queued and stop what runs
            _terminate(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    by_index = {r["index"]: r for r in results}
    # an axis named like a summary field (rate_hz, duration_s, scenario) keeps the value as written in the spec
    return [{"index": p.index, **({"draw": p.draw} if p.draw is not None else {}), **dict(p.values), **dict(p.derived),
             **{k: v for k, v in by_index[p.index].items() if k != "index" and k not in dict(p.values)},
             "scenario_file": p.scenario, "overrides": list(p.overrides)} for p in pts]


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
    """Rows without wall and CPU times: what must match between runs (local, Dask, or repeated)."""
    return [{k: v for k, v in r.items() if k not in ("wall_s", "cpu_s")} for r in rows]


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
                    "worst_max_error_m": max(r["max_error_m"] for r in ok) if ok else None,
                    "torque_hp_rms_nm": _mean(r["torque_hp_rms_nm"] for r in ok)})
    return out


def _mean(values) -> float | None:
    vs = [v for v in values if v is not None and not math.isnan(v)]
    return sum(vs) / len(vs) if vs else None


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


def _band(x: float, edges: tuple[float, ...]) -> str:
    if x < edges[0]:
        return f"< {_num(edges[0])}"
    for lo, hi in zip(edges, edges[1:]):
        if x <= hi:
            return f"{'[' if lo == edges[0] else '('}{_num(lo)}, {_num(hi)}]"
    return f"> {_num(edges[-1])}"


def band_table(rows: list[dict], hm: HeatmapSpec) -> str:
    """A random sweep's table: a row per ``by`` value and band of x (``bins`` edges, upper edge
    inclusive; default 4 equal bands): points, diverged, failed, mean and worst of the value,
    worst max_error_m, mean torque_hp_rms_nm of the runs that did not diverge."""
    xs = [r[hm.x] for r in rows]
    edges = tuple(hm.bins) or tuple(min(xs) + (max(xs) - min(xs)) * i / 4 for i in range(5))
    groups: dict[tuple, list[dict]] = {}
    order = sorted(edges)
    for r in sorted(rows, key=lambda r: r[hm.x]):
        groups.setdefault((r.get(hm.by) if hm.by else None, _band(r[hm.x], order)), []).append(r)
    value = LABELS.get(hm.value, hm.value)
    head = ([hm.by] if hm.by else []) + [LABELS.get(hm.x, hm.x), "points", "diverged", "failed", f"mean {value}",
                                         f"worst {value}", "worst max (m)", f"mean {LABELS['torque_hp_rms_nm']}"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for b in _order(r.get(hm.by) if hm.by else None for r in rows):
        for (gb, band), rs in groups.items():
            if gb != b:
                continue
            ok = [r for r in rs if not r["error"] and not r["diverged"]]
            cells = ([str(b)] if hm.by else []) + [band, str(len(rs)), str(sum(1 for r in rs if not r["error"] and r["diverged"])),
                                                   str(sum(1 for r in rs if r["error"]))]
            cells += [_num(_mean(r[hm.value] for r in ok)) if ok else "", _num(max(r[hm.value] for r in ok)) if ok else "",
                      _num(max(r["max_error_m"] for r in ok)) if ok else "",
                      _num(_mean(r["torque_hp_rms_nm"] for r in ok)) if ok else ""]
            lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"mean and worst {hm.value}, worst max_error_m and mean torque_hp_rms_nm of the runs that did not diverge.")
    return "\n".join(lines) + "\n"


def markdown_table(rows: list[dict], hm: HeatmapSpec | None, axis_names: tuple[str, ...] = (), random: bool = False) -> str:
    """The README table: a row per (x, y), each ``by`` value's mean value, worst max and mean
    torque_hp_rms_nm side by side; a random sweep's: bands of x (:func:`band_table`).
    Without a heatmap spec: one row per point."""
    if hm is not None and random:
        return band_table(rows, hm)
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
        head += [prefix + LABELS.get(hm.value, hm.value), prefix + "max (m)", prefix + LABELS["torque_hp_rms_nm"]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for x, y in _order((g["x"], g["y"]) for g in groups):
        row = [_num(x), _num(y)]
        for b in bys:
            g = cells.get((b, x, y))
            hp = g["torque_hp_rms_nm"] if g is not None else None
            row += [_cell(g, "mean"), _cell(g, "worst_max_error_m"), _num(hp) if hp is not None else ""]
        lines.append("| " + " | ".join(row) + " |")
    n = max(g["n"] for g in groups)
    lines.append("")
    lines.append(f"{n} run(s) per cell: mean {hm.value}, worst max_error_m and mean torque_hp_rms_nm of the runs that did not diverge; "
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


def columns(sweep: Sweep) -> list[str]:
    """results.csv's columns (results.json's rows add scenario_file and overrides)."""
    return ["index", *(["draw"] if sweep.mode == "random" else []), *sweep.axis_names, *sweep.derived_keys,
            *(k for k in SUMMARY if k not in sweep.axis_names), "error", "wall_s", "cpu_s"]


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
    doc = {"name": sweep.name, "spec": sweep.path, "scenario": sweep.scenario or dict(sweep.scenario_files), "mode": sweep.mode,
           "axes": {a.name: list(a.keys) for a in sweep.axes}, "fixed": list(sweep.fixed),
           "heatmap": None if sweep.heatmap is None else vars(sweep.heatmap), "wall_s": round(wall_s, 2),
           "rows": [{c: json_ready(r.get(c)) for c in [*cols, "scenario_file", "overrides"]} for r in rows]}
    (out / "results.json").write_text(json.dumps(doc, indent=1, allow_nan=True) + "\n")
    table = markdown_table(rows, sweep.heatmap, sweep.axis_names, random=sweep.mode == "random")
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
