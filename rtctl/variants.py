"""The two controller variants behind one interface, for the sim, the node and the sweep.

``observe(t_m, values)`` takes a state estimate measured at t_m; ``observe_raw(...)`` and
``observe_gps(...)`` take raw sensors; ``command(t, now)`` returns the tick's ControlOutput
(t: trajectory time, now: the measurements' time base). ``state()`` is the state the law used.

- paper: the faithful baseline: the newest estimate goes straight into the law (12)/(18)/(22).
  From raw sensors it gets the same fusion as the enhanced variant without the observer.
- enhanced: rtctl.enhanced (prediction to now, disturbance observer, filtering).
"""
from __future__ import annotations

from dataclasses import replace

from .controller import TrackingController
from .enhanced import EnhancedController


class PaperController:
    def __init__(self, robot, cfg, trajectory, xi0: float = 0.0):
        self.law = TrackingController(robot, cfg, trajectory, xi0)
        self.stabilizer_state = self.law.stabilizer_state     # the stabilizer's bound method
        self.x = None

    def reset(self, xi0=None) -> None:
        self.law.reset(xi0)
        self.x = None

    def restart(self, xi0: float) -> None:
        """A new run of the law (START): its states reset, the estimate kept."""
        self.law.reset(xi0)

    def coast(self, now: float, motor_torque) -> None:
        """A tick the law did not command (a hold's stand-still law): nothing to advance."""

    def observe(self, t_m: float, values) -> None:
        self.x = tuple(values)

    def observer_state(self):
        return None

    def state(self):
        return self.x

    def command(self, t: float, now: float):
        return self.law.step(t, *self.x)


def make_controller(scenario, initial_state=None, trajectory=None):
    """The configured variant; in raw-sensor mode a fusion-based one, primed with the initial
    state (a robot knows where it starts; GPS alone has no heading at rest). ``trajectory``:
    what the law tracks (default: the scenario's, as configured)."""
    c = scenario.controller
    robot = scenario.robot
    from .trajectory import make_trajectory
    traj = trajectory or make_trajectory(scenario.trajectory)
    raw = scenario.controller.input == "raw"
    if c.variant == "enhanced":
        ctrl = EnhancedController(robot, c, traj, scenario.initial.xi)
    elif raw:
        ctrl = EnhancedController(robot, replace(c, enhanced=replace(c.enhanced, observer=False)), traj, scenario.initial.xi)
    else:
        return PaperController(robot, c, traj, scenario.initial.xi)
    if raw and initial_state is not None:
        ctrl.pred.measure(0.0, initial_state)
    return ctrl
