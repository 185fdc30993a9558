"""What a run records, shared by `rtctl run` and the simulator (`rtctl sim`, `demo`, `firmware-sim`).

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
from .recorder import encode_tick, terrain_attachment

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
    """The scenario, the DBC and (``terrain``: an object with ``describe()``; by default the one
    a simulator's scenario describes, ``scenario.log_terrain()``) the soil map."""
    if terrain is None and hasattr(scenario, "log_terrain"):
        terrain = scenario.log_terrain()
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
