"""What a run records, shared by `rtctl sim`, `rtctl demo`, `rtctl run` and `firmware-sim`.

`rtctl run` hands the recorder the tick's parts as they are (``tick_tuple``'s arguments: the
tick's ControlOutput, counters, estimate; ``encode_tick_parts``), the in-process simulator a
flat tuple (``tick_tuple``); the recorder's writer thread turns either into the ``rtctl.Tick``
dict. Metadata and attachments describe the run so that a
log file is self-contained: the resolved scenario, versions, host, rate, the DBC, the terrain.
"""
from __future__ import annotations

import json
import math
import platform
import socket
import sys
from pathlib import Path

import yaml

from . import __version__
from .resources import dbc_path
from .controller import ControlOutput
from .recorder import (Recorder, encode_tick, encode_truth, log_message, path_scene_update, pose_message,
                       terrain_attachment, transform_message)

NS = 1_000_000_000


def tick_tuple(out, tick: int, state: str, lateness, compute, est, age, stab_state, observer=None) -> tuple:
    """The rtctl.Tick record of one tick as a flat tuple (recorder.TICK_TUPLE order);
    ``observer``: the enhanced variant's eps_hat (a 2-tuple) or None."""
    r = out.ref
    est = est or (math.nan,) * 6
    return (out.t, tick, state, lateness, compute, r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7],
            est[0], est[1], est[2], est[3], est[4], est[5], age,
            out.e1, out.e2, out.ev1, out.ev2, out.ea1, out.ea2,
            out.xi, out.u1, out.u2, out.v1, out.v2, out.r1, out.r2, stab_state,
            out.tau_left_raw, out.tau_right_raw, tuple(out.motor_torque), out.saturated, out.anti_windup, out.singular,
            observer)


def encode_tick_parts(parts: tuple) -> dict:
    """The /rtctl/tick encoder for what ControllerNode.record hands over: ``tick_tuple``'s
    arguments (the tick's ControlOutput, counters, estimate, ...), turned into the record in the
    writer thread. A tick without the law hands (t, motor torque commanded) for its output: the
    idle ControlOutput is built here (27 fields: 5 us, more than the rest of the hand-off)."""
    out = parts[0]
    if out.__class__ is tuple:
        parts = (ControlOutput.idle(*out), *parts[1:])
    return encode_tick(tick_tuple(*parts))


def run_metadata(scenario, source: str, **extra) -> dict:
    meta = {
        "source": source, "scenario": scenario.name,
        "config_yaml": yaml.safe_dump(scenario.to_dict(), sort_keys=False),
        "version": __version__, "python": sys.version.split()[0], "host": socket.gethostname(),
        "platform": platform.platform(), "rate_hz": repr(scenario.controller.rate_hz),
        "robot_a": repr(scenario.robot.a), "robot_b": repr(scenario.robot.b), "robot_t": repr(scenario.robot.t),
        "settle_s": repr(scenario.settle_s), "d0": repr(scenario.controller.d0),
        **{k: json.dumps(v) for k, v in scenario.models().items()},   # the controller's model and the plant
    }
    meta.update({k: str(v) for k, v in extra.items()})
    return {"rtctl": meta}


def run_attachments(scenario, terrain=None) -> list:
    att = [("scenario.yaml", "application/yaml", yaml.safe_dump(scenario.to_dict(), sort_keys=False).encode())]
    dbc = Path(scenario.bus.dbc) if scenario.bus.dbc else dbc_path()   # the DBC the run used
    if dbc.is_file():
        att.append((dbc.name, "text/plain", dbc.read_bytes()))
    if terrain is not None:
        d = terrain.describe()
        if d["kind"] == "grid":
            att.append(terrain_attachment(mu=d["mu"], f_r=d["f_r"], x=d["x"], y=d["y"]))
        else:
            att.append(terrain_attachment(mu=d["mu"], f_r=d["f_r"]))
    return att


def reference_points(traj, duration: float, step: float = 0.25):
    n = int(duration / step) + 1
    return [traj.sample(k * step)[:2] for k in range(n)]


class SimRecorder:
    """Flight record of an in-process run: ticks, truth, pose for Foxglove, events."""

    POSE_EVERY = 20  # ticks between pose/tf messages (25-50 Hz is plenty for the 3D panel)

    def __init__(self, path, scenario, source: str = "sim", threaded: bool = False):
        from .terrain import make_terrain
        from .trajectory import make_trajectory
        self.scenario = scenario
        terrain = make_terrain(scenario.terrain)
        self.rec = Recorder(path, metadata=run_metadata(scenario, source), threaded=threaded,
                            attachments=run_attachments(scenario, terrain))
        r = self.rec
        self.ch_tick = r.register("/rtctl/tick", encode=encode_tick)
        self.ch_truth = r.register("/sim/truth", encode=encode_truth)
        self.ch_pose = r.register("/robot/pose")
        self.ch_tf = r.register("/tf")
        self.ch_events = r.register("/events")
        self.ch_ref = r.register("/reference")
        self.d0 = scenario.controller.d0
        rb = scenario.robot
        r.put(self.ch_ref, 0, path_scene_update(0, reference_points(make_trajectory(scenario.trajectory), scenario.duration_s),
                                                robot=(rb.a, rb.b, rb.t)))
        for w in scenario.warnings:
            self.event(0.0, "WARNING", w)
        self.on_terrain = True

    def event(self, t: float, level: str, text: str) -> None:
        self.rec.put(self.ch_events, int(t * NS), log_message(int(t * NS), level, text, name="rtctl.sim"))

    def tick(self, t, k, out, est, x, stab_state, plant, observer=None) -> None:
        """One tick: the controller's view (estimate ``est``) and the truth ``x``."""
        t_ns = int(round(t * NS))
        rec = self.rec
        rec.put(self.ch_tick, t_ns, tick_tuple(out, k, "RUNNING", None, None, est, 0.0, stab_state, observer))
        zx, zy = plant.point_d(self.d0)
        rec.put(self.ch_truth, t_ns, (t, x[0], x[1], x[2], x[3], x[4], x[5], zx, zy, plant.mu, plant.f_r,
                                      tuple(plant.applied), plant.on_terrain))
        if plant.on_terrain != self.on_terrain:
            self.on_terrain = plant.on_terrain
            self.event(t, "WARNING" if not plant.on_terrain else "INFO",
                       f"robot {'left' if not plant.on_terrain else 're-entered'} the terrain grid at "
                       f"X = {x[0]:.2f}, Y = {x[1]:.2f}" + (" (soil held at the edge value)" if not plant.on_terrain else ""))
        if k % self.POSE_EVERY == 0:
            rec.put(self.ch_pose, t_ns, pose_message(t_ns, x[0], x[1], x[2]))
            rec.put(self.ch_tf, t_ns, transform_message(t_ns, x[0], x[1], x[2]))

    def finish(self, result) -> None:
        t = result.ticks / result.rate_hz
        if result.diverged:
            self.event(t, "ERROR", f"diverged: error of D above 5 m at t = {t:.2f} s")
        self.event(t, "INFO", f"end of run: rms {result.rms_error_m:.4f} m, max {result.max_error_m:.4f} m after {result.settle_s} s")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.rec.close()
