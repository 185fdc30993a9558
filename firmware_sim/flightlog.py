"""The flight record of an in-process run (`rtctl sim`): the controller's ticks, the plant's
truth, the pose for Foxglove, events."""
from __future__ import annotations

from rtctl.flightlog import NS, reference_points, run_attachments, run_metadata, tick_tuple
from rtctl.recorder import (Recorder, encode_tick, encode_truth, log_message, path_scene_update, pose_message,
                            transform_message)
from rtctl.trajectory import make_trajectory

from .terrain import make_terrain


class SimRecorder:
    """Flight record of an in-process run: ticks, truth, pose for Foxglove, events."""

    POSE_EVERY = 20  # ticks between pose/tf messages (25-50 Hz is plenty for the 3D panel)

    def __init__(self, path, scenario, source: str = "sim", threaded: bool = False):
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
