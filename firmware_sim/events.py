"""Scripted fault events of a scenario, on plant time, for `firmware-sim`.

The estimate-side events (delay, noise, freeze) act inside :class:`~firmware_sim.sensors.
EstimateStream`; this module only tells the node which events start or end at a tick (so that
each transition is logged once) and which bus/drive/soil events are active now. Nothing here
reads a clock: the node passes plant time.
"""
from __future__ import annotations

import math

from .config import Event


class EventSchedule:
    """Active set of ``scenario.events`` at plant time t; ``update(t)`` returns the transitions."""

    def __init__(self, events: tuple[Event, ...]):
        self.events = list(events)
        self._on = [False] * len(self.events)
        self.active: list[Event] = []

    def update(self, t: float) -> list[tuple[str, Event]]:
        """Advance to plant time t; return ``[("start" | "end", event), ...]`` in event order."""
        changes = []
        for i, e in enumerate(self.events):
            on = e.active(t + 1e-9)  # tolerate k*T rounding at the boundaries
            if on != self._on[i]:
                self._on[i] = on
                changes.append(("start" if on else "end", e))
        if changes:
            self.active = [e for i, e in enumerate(self.events) if self._on[i]]
        return changes

    def any(self, kind: str) -> bool:
        return any(e.kind == kind for e in self.active)

    def of(self, kind: str) -> list[Event]:
        return [e for e in self.active if e.kind == kind]


def describe(e: Event) -> str:
    """One line for /events: the kind and only the parameters that matter for it."""
    keys = {"delay": ("delay_s",), "noise": ("sigma", "peak"), "corrupt": ("fraction",),
            "motor_fail": ("motor", "gain"), "soil_patch": ("center", "radius", "mu", "f_r")}.get(e.kind, ())
    args = ", ".join(f"{k}={getattr(e, k)}" for k in keys)
    span = f"for {e.duration_s} s" if e.duration_s else "to the end"
    return f"{e.kind}({args}) at {e.at_s} s {span}"


class PatchedTerrain:
    """The scenario's terrain with the active ``soil_patch`` events laid over it.

    ``patches`` is set by the node at each tick (the plant looks the soil up per sub-step and
    must not need the time). Inside a patch the soil is the patch's; ``on_terrain`` stays the
    base terrain's.
    """

    def __init__(self, base):
        self.base = base
        self.patches: list[Event] = []

    def soil(self, X: float, Y: float):
        mu, f_r, inside = self.base.soil(X, Y)
        for p in self.patches:
            if math.hypot(X - p.center[0], Y - p.center[1]) <= p.radius:
                return p.mu, p.f_r, inside
        return mu, f_r, inside

    def describe(self) -> dict:
        return self.base.describe()
