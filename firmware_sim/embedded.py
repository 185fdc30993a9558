"""Controller and simulator on one in-process bus (python-can ``virtual``), in lock-step.

What `rtctl demo` runs: the same ControllerNode as `rtctl run --sync` and the same
FirmwareNode as `firmware-sim --mode lockstep`, talking only through the DBC's frames on a
virtual bus, the simulator in a thread. No network, no second process.
"""
from __future__ import annotations

import os
import threading
from dataclasses import replace


def run_embedded(scenario, ctl_log=None, sim_log=None) -> tuple[dict, dict]:
    """Run the scenario over a virtual bus; returns (controller stats, simulator summary)."""
    import can

    from rtctl.can.codec import DEFAULT_DBC, Codec
    from rtctl.flightlog import run_attachments, run_metadata
    from rtctl.loop import run_lockstep
    from rtctl.node import ControllerNode
    from rtctl.recorder import Recorder
    from rtctl.transport import Transport

    from .node import FirmwareNode, run_lockstep as sim_lockstep

    channel = f"rtctl-embedded-{os.getpid()}-{id(scenario)}"
    scenario = replace(scenario, bus=replace(scenario.bus, interface="virtual", channel=channel))
    codec = Codec.from_dbc(scenario.bus.dbc or DEFAULT_DBC)
    sim_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    ctl_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    ctl_rec = Recorder(ctl_log, metadata=run_metadata(scenario, "demo", mode="embedded lock-step"),
                       attachments=run_attachments(scenario)) if ctl_log else None
    sim = FirmwareNode(scenario, Transport(sim_bus, codec), mode="lockstep")
    sim_rec = None
    if sim_log:
        sim_rec = Recorder(sim_log, metadata=run_metadata(scenario, "firmware-sim", mode="embedded lock-step"),
                           attachments=run_attachments(scenario, sim.terrain.base))
        sim.set_recorder(sim_rec, 0.0)
    ctl = ControllerNode(scenario, codec, ctl_bus, recorder=ctl_rec, sync=True)
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("ended", sim_lockstep(sim)), name="firmware-sim")
    thread.start()
    try:
        run_lockstep(ctl, ctl_bus, scenario.controller.period, timeout_s=2.0)
    finally:
        thread.join()
        for rec in (ctl_rec, sim_rec):
            if rec is not None:
                rec.close()
        sim_bus.shutdown()
        ctl_bus.shutdown()
    return ctl.stats(), sim.summary(result.get("ended", "complete"))
