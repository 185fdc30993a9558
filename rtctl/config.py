"""Scenario configuration: robot, controller, trajectory, initial state, bus, runtime.

A scenario file composes the others: each section is either a mapping written inline or the
path (relative to the scenario file) of a YAML file holding that section. Dotted overrides
(``--set controller.rate_hz=500``) are applied to the composed tree before it is checked.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from .configio import ConfigError, FieldError, Sources, apply_override, build_dataclass, load_yaml, positive, to_plain

G = 9.81  # m/s^2


@dataclass(frozen=True)
class Robot:
    """Vehicle data (paper section 5 for the ATRV-2)."""

    name: str = "robot"
    a: float = 0.37            # m, G to front axle
    b: float = 0.55            # m, G to rear axle
    t: float = 0.315           # m, half the track width (the paper's 2t = 0.63 m)
    r: float = 0.2             # m, wheel radius
    m: float = 116.0           # kg
    I: float = 20.0            # kg m^2, yaw inertia about G
    g: float = G               # m/s^2
    motor_torque_limit: float = 125.0   # N m per motor (each side has two motors)
    top_speed: float = 2.0     # m/s; faster trajectories are refused at load (Scenario.speed_check)

    def check(self) -> None:
        positive(self, "a", "b", "t", "r", "m", "I", "g", "motor_torque_limit", "top_speed")


@dataclass(frozen=True)
class LinearGains:
    """Stabilizer (19): r = z_d''' + ka (z_d'' - z'') + kv (z_d' - z') + kp (z_d - z)."""

    ka: float = 9.0
    kv: float = 27.0
    kp: float = 27.0

    def closed_loop_poles(self) -> np.ndarray:
        return np.roots([1.0, self.ka, self.kv, self.kp])


@dataclass(frozen=True)
class RobustGains:
    """Stabilizer (22): C'(s) = (kv s + kp)(s + alpha)(s^2 + 2 zeta1 wn1 s + wn1^2)
    (s^2 + 2 zeta2 wn2 s + wn2^2) / (s^3 (s + p1)(s + p2))."""

    p1: float = 9.0
    p2: float = 5.0
    alpha: float = 1.5
    wn1: float = 1.5
    zeta1: float = 0.8
    wn2: float = 1.0
    zeta2: float = 1.0
    kv: float = 65.0
    kp: float = 97.5

    def numerator(self) -> np.ndarray:
        """Coefficients (highest power first) of the biproper factor's numerator."""
        n = np.polymul([1.0, self.alpha], [1.0, 2 * self.zeta1 * self.wn1, self.wn1 ** 2])
        return np.polymul(n, [1.0, 2 * self.zeta2 * self.wn2, self.wn2 ** 2])

    def denominator(self) -> np.ndarray:
        return np.polymul([1.0, 0.0, 0.0, 0.0], np.polymul([1.0, self.p1], [1.0, self.p2]))

    def closed_loop_poles(self) -> np.ndarray:
        """Roots of s^3 D(s) + (kv s + kp) N(s): the loop C'(s)/s^3 closed."""
        char = np.polyadd(np.polymul([1.0, 0.0, 0.0, 0.0], self.denominator()),
                          np.polymul([self.kv, self.kp], self.numerator()))
        return np.roots(char)


def _check_poles(poles: np.ndarray, key: str) -> None:
    worst = max(poles, key=lambda p: p.real)
    if worst.real >= 0:
        shown = f"{worst.real:.4g}{worst.imag:+.4g}j"
        raise FieldError(key, shown, "all closed-loop poles on the triple integrator in the left half plane "
                         f"(pole {shown} has real part >= 0)")


@dataclass(frozen=True)
class Adaptation:
    """Online estimates of m, I, mu and f_r (rtctl/adaptation.py), fed to the law."""

    enabled: bool = True
    filter_tau: float = 0.1         # s, the regressor's filter 1 / (tau s + 1)
    memory_s: float = 10.0          # s, forgetting time constant of the least squares
    period_s: float = 0.02          # s, an update at most this often
    min_speed: float = 0.2          # m/s, no update below (at rest nothing is excited)
    slip_min: float = 0.05          # m/s, the lateral and yaw equations only while a wheel pair slides faster
    max_age_s: float = 0.2          # s, the law runs on the estimates only while the newest measurement is this fresh
    noise_var: float = 400.0        # N^2, the equations' residual variance (unmodelled, noise)
    min_excitation: float = 0.05    # an equation updates when its regressor's prior information exceeds this x noise_var
    m_range: tuple[float, float] = (0.5, 2.0)     # x robot.m
    I_range: tuple[float, float] = (0.5, 2.5)     # x robot.I
    mu_range: tuple[float, float] = (0.05, 2.0)   # lateral friction coefficient
    f_r_range: tuple[float, float] = (0.0, 0.5)   # rolling resistance coefficient

    def check(self) -> None:
        positive(self, "filter_tau", "memory_s", "period_s", "noise_var", "slip_min")
        for name in ("m_range", "I_range", "mu_range", "f_r_range"):
            lo, hi = getattr(self, name)
            if not 0 <= lo < hi:
                raise FieldError(name, [lo, hi], "a range [low, high] with 0 <= low < high")
        if self.m_range[0] <= 0 or self.I_range[0] <= 0:
            bad = "m_range" if self.m_range[0] <= 0 else "I_range"
            raise FieldError(bad, list(getattr(self, bad)), "a range of positive factors")


@dataclass(frozen=True)
class Enhanced:
    """The enhanced variant's parts (rtctl/enhanced.py), each switchable."""

    predictor: bool = True        # delay compensation: predict the state to now
    observer: bool = True         # disturbance observer on eps of (21)
    tau_pos: float = 1.0          # s, position filter time constant (noisy positions)
    k_vel: float = 1.0            # gain on velocity innovations of state estimates ...
    k_vel_fresh: float = 0.5      # ... and of those fresher than fresh_age_s
    fresh_age_s: float = 0.06     # s
    k_theta: float = 1.0          # gain on heading innovations of state estimates
    tau_eps: float = 0.1          # s, disturbance observer time constant ...
    eps_delay_factor: float = 1.0  # ... at least this many times the measurement's age
    gyro_k: float = 0.2           # raw mode: gain on yaw-rate innovations per tick
    wheel_k: float = 0.2          # raw mode: gain on wheel-speed vx innovations per tick
    gps_k_pos: float = 0.1        # raw mode: gain on GPS position innovations per fix
    gps_k_theta: float = 0.05     # raw mode: heading correction per metre of cross-track innovation
    raw_icr_x: float = 0.37       # m, raw mode: ICR abscissa for the unmeasured skid (x_c -> a in turns)
    adaptation: Adaptation = field(default_factory=Adaptation)

    def check(self) -> None:
        positive(self, "tau_pos", "tau_eps")
        positive(self, "fresh_age_s")
        for k in ("k_vel", "k_vel_fresh", "k_theta", "gyro_k", "wheel_k", "gps_k_pos", "gps_k_theta"):
            if not 0 <= getattr(self, k) <= 1:
                raise FieldError(k, getattr(self, k), "a gain in [0, 1]")


@dataclass(frozen=True)
class Controller:
    variant: Literal["paper", "enhanced"] = "paper"
    # what the controller reads: the robot's state estimates, or raw GPS, gyro and wheel
    # speeds that it fuses itself (docs/enhanced.md)
    input: Literal["estimates", "raw"] = "estimates"
    enhanced: Enhanced = field(default_factory=Enhanced)
    d0: float = 0.18                # m, point D ahead of G; operative ICR constraint vy + d0 w = 0
    rate_hz: float = 1000.0
    stabilizer: Literal["robust", "linear"] = "robust"
    linear: LinearGains = field(default_factory=LinearGains)
    robust: RobustGains = field(default_factory=RobustGains)
    mu_hat: float = 0.895
    f_r_hat: float = 0.1
    sign_eps: float = 0.01          # m/s, regularized sign tanh(v / eps) in the terrain compensation
    # eta2 = -d0 w (yaw rate) or eta2 = vy (lateral velocity); see README "eta2 source".
    eta2_source: Literal["yaw_rate", "lateral_velocity"] = "yaw_rate"
    # Velocities the terrain compensation R_x, F_y, M_r is evaluated on: the measured body
    # velocities, or the constrained ones (eta1, eta2, -eta2/d0); see README.
    compensation: Literal["measured", "constrained"] = "measured"
    # 1/eta1 is replaced by eta1/eta1_min^2 for |eta1| < eta1_min: continuous, odd, bounded.
    eta1_min: float = 0.2
    anti_windup: bool = True
    anti_windup_tau: float = 0.1    # s, the window in which a sustained saturation pulls xi (controller.py)

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def check(self) -> None:
        positive(self, "d0", "sign_eps", "eta1_min", "anti_windup_tau")
        if not 10.0 <= self.rate_hz <= 5000.0:
            raise FieldError("rate_hz", self.rate_hz, "a rate within [10, 5000] Hz")
        if not (self.mu_hat >= 0 and self.f_r_hat >= 0):
            raise FieldError("mu_hat" if self.mu_hat < 0 else "f_r_hat",
                             self.mu_hat if self.mu_hat < 0 else self.f_r_hat, "a non-negative number")
        if self.stabilizer == "robust":
            for name in ("p1", "p2"):
                if not getattr(self.robust, name) > 0:
                    raise FieldError(f"robust.{name}", getattr(self.robust, name), "a positive pole (rad/s)")
            if self.robust.p1 == self.robust.p2:
                raise FieldError("robust.p2", self.robust.p2, "a pole distinct from p1")
            _check_poles(self.robust.closed_loop_poles(), "robust")
        else:
            _check_poles(self.linear.closed_loop_poles(), "linear")


@dataclass(frozen=True)
class Trajectory:
    """The desired path of point D. Each kind uses its own keys:

    - polynomial: ``x``, ``y`` coefficients in ascending powers of t; ``t_end``.
    - spline: ``waypoints`` [[t, x, y], ...] (C2 cubic, clamped); ``start_velocity``, ``end_velocity``.
    - circle: ``center``, ``radius``, ``speed`` (m/s, sign = direction), ``phase`` (rad).
    - figure8: ``center``, ``size`` [A, B] (half-width along x, half-height along y), ``period``.
    """

    kind: Literal["polynomial", "spline", "circle", "figure8"] = "polynomial"
    name: str = ""
    x: tuple[float, ...] = ()
    y: tuple[float, ...] = ()
    t_end: float | None = None
    waypoints: tuple[tuple[float, float, float], ...] = ()
    start_velocity: tuple[float, float] = (0.0, 0.0)
    end_velocity: tuple[float, float] = (0.0, 0.0)
    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0
    speed: float = 0.0
    phase: float = 0.0
    size: tuple[float, float] = (0.0, 0.0)
    period: float = 0.0
    # world: the trajectory as written; start_pose: moved and turned so that it begins at point
    # D of the pose where the operator's START was given, heading along the robot
    anchor: Literal["world", "start_pose"] = "world"

    def check(self) -> None:
        if self.kind == "polynomial":
            if not self.x or not self.y:
                raise FieldError("x" if not self.x else "y", list(self.x or self.y), "polynomial coefficients (ascending powers)")
        elif self.kind == "spline":
            if len(self.waypoints) < 2:
                raise FieldError("waypoints", [list(w) for w in self.waypoints], "at least two [t, x, y] waypoints")
            times = [w[0] for w in self.waypoints]
            for i in range(1, len(times)):
                if not times[i] > times[i - 1]:
                    raise FieldError(f"waypoints[{i}][0]", times[i], f"a time after {times[i - 1]} (strictly increasing)")
        elif self.kind == "circle":
            positive(self, "radius")
            if self.speed == 0:
                raise FieldError("speed", self.speed, "a non-zero speed in m/s")
        elif self.kind == "figure8":
            positive(self, "period")
            if not (self.size[0] > 0 and self.size[1] > 0):
                raise FieldError("size", list(self.size), "two positive half-sizes [A, B] in m")
        if self.t_end is not None and not self.t_end > 0:
            raise FieldError("t_end", self.t_end, "a positive time in s")


@dataclass(frozen=True)
class Initial:
    X: float = 0.0
    Y: float = 0.0
    theta_deg: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    w: float = 0.0
    xi: float = 0.0

    @property
    def theta(self) -> float:
        return math.radians(self.theta_deg)


@dataclass(frozen=True)
class Bus:
    """The python-can bus (``can.Bus(interface=..., channel=...)``)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    hop_limit: int = 0
    receive_own_messages: bool = False
    extra: dict = field(default_factory=dict, hash=False)
    dbc: str = ""                    # the robot's own DBC (relative to the file that sets it); "": the shipped atrv2.dbc


@dataclass(frozen=True)
class Runtime:
    """The controller node on the robot: watchdogs, faults, safe stop, real-time settings."""

    stale_periods: int = 25          # no estimate newer than this many periods: stale-estimate fault
    max_age_s: float = 0.5           # an estimate older than this: stale-estimate fault
    invalid_limit: int = 20          # rejected estimate frames within one second: invalid-estimate fault
    max_tracking_error_m: float = 1.5
    singular_speed: float = 0.3      # |eta1| < eta1_min while the reference moves faster ...
    singular_s: float = 1.0          # ... for longer than this: singularity fault
    safe_stop: Literal["zero", "ramp"] = "zero"
    ramp_s: float = 0.5              # safe_stop: ramp -- torques go linearly to zero over this time
    sched_priority: int = 0          # SCHED_FIFO priority (1-99); 0: normal scheduling
    cpu: int = -1                    # pin to this CPU; -1: no affinity
    mlockall: bool = False
    dma_latency: bool = False        # hold /dev/cpu_dma_latency at 0 while running
    spin_us: int = 0                 # sleep to this many us before the deadline, then spin
    rx_in_slack: bool = True         # a thread receives and validates frames between ticks
    lockstep_spin_us: int = 300      # --sync: poll this long for the next frame before sleeping in recv
    # auto: the run starts at the first fresh estimate (simulation, HIL); operator: DISARMED
    # until the operator's ARM and START (the robot's way; also after a restart)
    start: Literal["auto", "operator"] = "auto"
    hold_accel: float = 0.5          # m/s^2, the reference's speed change at START, HOLD, RESUME, the end
    hold_min_s: float = 0.5          # s, the shortest such ramp

    def check(self) -> None:
        positive(self, "stale_periods", "max_age_s", "invalid_limit", "max_tracking_error_m", "ramp_s", "singular_s",
                 "hold_accel", "hold_min_s")
        for name in ("spin_us", "lockstep_spin_us"):
            if getattr(self, name) < 0:
                raise FieldError(name, getattr(self, name), "a time in microseconds >= 0 (0: off)")
        if not 0 <= self.sched_priority <= 99:
            raise FieldError("sched_priority", self.sched_priority, "0 (off) or a SCHED_FIFO priority 1-99")


@dataclass(frozen=True)
class Scenario:
    """What the robot's controller is configured with: the robot (its model), the controller,
    the trajectory, the start state, the bus and the runtime. A simulator installed alongside
    extends it with its own sections (``scenario_class``), so one file configures both ends of
    a HIL run; rtctl itself never names them."""

    SECTIONS: ClassVar[tuple[str, ...]] = ("robot", "controller", "trajectory", "initial", "bus", "runtime")
    # section -> its key holding a file path, resolved relative to the section's own file
    SECTION_PATHS: ClassVar[dict[str, str]] = {}

    name: str = "scenario"
    duration_s: float = 10.0
    settle_s: float = 10.0
    robot: Robot = field(default_factory=Robot)
    controller: Controller = field(default_factory=Controller)
    trajectory: Trajectory = field(default_factory=Trajectory)
    # more trajectories the operator can choose at START (OperatorCmd.Trajectory k: the k-th)
    trajectories: tuple[Trajectory, ...] = ()
    initial: Initial = field(default_factory=Initial)
    bus: Bus = field(default_factory=Bus)
    runtime: Runtime = field(default_factory=Runtime)
    # A trajectory faster than robot.top_speed is refused; "warn" accepts it (the paper's own
    # trajectory reaches 5 m/s at t = 50 s) and the summary says so.
    speed_check: Literal["refuse", "warn"] = "refuse"
    # Not a YAML key: the folder that relative paths resolve against.
    base_dir: str = field(default=".", compare=False)
    warnings: tuple[str, ...] = field(default=(), compare=False)

    def check(self) -> None:
        positive(self, "duration_s")
        if not 0 <= self.settle_s < self.duration_s:
            raise FieldError("settle_s", self.settle_s, f"a time in [0, duration_s = {self.duration_s})")
        if not 0 < self.controller.d0 < self.robot.a:
            raise FieldError("controller.d0", self.controller.d0, f"0 < d0 < a = {self.robot.a} m (ICR inside the wheelbase)")
        te = self.trajectory.t_end
        if self.trajectory.kind == "spline":
            te = self.trajectory.waypoints[-1][0]
        if te is not None and self.duration_s > te + 1e-9:
            raise FieldError("duration_s", self.duration_s, f"at most the trajectory's end time {te} s")

    def models(self) -> dict:
        """The robot model(s), for summaries and log metadata (a simulator adds its plant's)."""
        return {"robot": to_plain(self.robot)}

    def validate(self, sources: Sources) -> "Scenario":
        """Checks that need files or other sections; returns the scenario (with warnings)."""
        if self.bus.dbc and not Path(self.bus.dbc).is_file():
            raise ConfigError(f"{sources.of('bus.dbc')}: bus.dbc: {self.bus.dbc!r}: expected the path of a DBC file "
                              f"(empty: the shipped atrv2.dbc)")
        # Trajectory feasibility needs the robot: checked here so the error names the trajectory.
        from .trajectory import check_feasible, make_trajectory
        try:
            check_feasible(make_trajectory(self.trajectory), self.robot, self.duration_s)
        except FieldError as exc:
            if self.speed_check == "warn":
                return replace(self, warnings=(f"trajectory: {exc.value} exceeds robot.top_speed = "
                                               f"{self.robot.top_speed} m/s (accepted: speed_check: warn)",))
            raise ConfigError(f"{sources.of('trajectory')}: trajectory.{exc.key}: {exc.value}: expected {exc.expected}") from None
        return self

    def to_dict(self) -> dict:
        d = to_plain(self)
        d.pop("base_dir", None)
        d.pop("warnings", None)
        return d


ENTRY_POINT_GROUP = "rtctl.scenario"


def scenario_class(keys=()) -> type[Scenario]:
    """The scenario type a file with top-level ``keys`` loads into: :class:`Scenario`, or, when
    some key is not one of its own, the subclass a package installed alongside registers under
    the entry point group ``rtctl.scenario`` (the simulator: its plant, sensors and events) --
    found by metadata, never imported by name, and not loaded for a robot's own file."""
    own = {f.name for f in dataclasses.fields(Scenario) if f.init}
    if all(k in own for k in keys):
        return Scenario
    from importlib.metadata import entry_points
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        cls = ep.load()
        if isinstance(cls, type) and issubclass(cls, Scenario):
            return cls
    return Scenario     # the unknown keys are then reported as such


def compose(path: str | Path, cls: type[Scenario] = Scenario) -> tuple[dict, Sources, Path]:
    """Read a scenario file and inline the section files of ``cls``'s sections; remember where
    each came from."""
    path = Path(path)
    tree = load_yaml(path)
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: <top>: {tree!r}: expected a mapping (a scenario)")
    sources = Sources(str(path))
    base = path.parent
    for section in cls.SECTIONS:
        ref = tree.get(section)
        extra = {}
        if isinstance(ref, dict) and "include" in ref:   # {include: FILE, key: value, ...}
            extra = dict(ref)
            ref = extra.pop("include")
            if not isinstance(ref, str):
                raise ConfigError(f"{path}: {section}.include: {ref!r}: expected the path of a YAML file")
        if isinstance(ref, str):
            sub = _section_file(path, section, ref)
            data = load_yaml(sub)
            if data is not None and not isinstance(data, dict):
                raise ConfigError(f"{sub}: <top>: {data!r}: expected a mapping ({section})")
            tree[section] = _merge(data or {}, extra)
            sources.set(section, str(sub))
            for key in _keypaths(extra, section):
                sources.set(key, str(path))
            key = cls.SECTION_PATHS.get(section)
            if key and tree[section].get(key):
                tree[section][key] = str((sub.parent / tree[section][key]).resolve())
    bus = tree.get("bus")
    if isinstance(bus, dict) and isinstance(bus.get("dbc"), str) and bus["dbc"]:   # relative to the file that sets it
        bus["dbc"] = str((Path(sources.of("bus.dbc")).parent / bus["dbc"]).resolve())
    return tree, sources, base


def _section_file(path: Path, section: str, ref: str) -> Path:
    """A section's file: ``ref`` relative to the scenario file; when that does not exist and
    ``ref`` is relative, the shipped file it names (rtctl.resources.section_file: the file
    name, .yaml added if it has none, in the section's shipped folder -- ``robot: atrv2`` or
    ``robot: ../robot/atrv2.yaml``). Neither: a ConfigError naming both places tried."""
    from .resources import SECTION_DIRS, section_file, section_names
    sub = (path.parent / ref).resolve()
    if sub.exists() or Path(ref).is_absolute():
        return sub
    shipped = section_file(section, ref)
    if shipped is not None:
        return shipped
    if section not in SECTION_DIRS:
        raise ConfigError(f"{path}: {section}: {ref!r}: no such file {sub} (a {section} section has no shipped files)")
    raise ConfigError(f"{path}: {section}: {ref!r}: no such file {sub}, and no shipped {SECTION_DIRS[section]}/"
                      f"{Path(ref).name}{'' if Path(ref).suffix else '.yaml'} (shipped: {', '.join(section_names(section))})")


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _keypaths(d: dict, prefix: str):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _keypaths(v, f"{prefix}.{k}")
        else:
            yield f"{prefix}.{k}"


def load_scenario(path: str | Path, overrides: list[str] | tuple[str, ...] = (), cls: type[Scenario] | None = None) -> Scenario:
    """Load, compose, override, check into ``cls`` (default: :func:`scenario_class`). Raises
    ConfigError with a precise message."""
    if cls is None:
        top = load_yaml(Path(path))
        cls = scenario_class(top if isinstance(top, dict) else ())
    tree, sources, base = compose(path, cls)
    tree.setdefault("name", Path(path).stem)
    for assignment in overrides:
        apply_override(tree, assignment, sources)
    scenario = build_dataclass(cls, tree, "", sources)
    return replace(scenario, base_dir=str(base)).validate(sources)
