"""The simulator's configuration: terrain, plant (and where it is not the controller's model),
sensors, scripted events, the drive firmware; :class:`SimScenario` adds these sections to
rtctl's :class:`~rtctl.config.Scenario`, so one file configures the controller and the
simulator of a HIL run. Registered with rtctl as the entry point ``rtctl.scenario``."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace
from typing import ClassVar, Literal, get_type_hints

from rtctl.config import Robot, Scenario
from rtctl.configio import ConfigError, FieldError, Sources, positive, to_plain


def _plant_robot_check(self) -> None:
    for f in dataclasses.fields(self):
        v = getattr(self, f.name)
        if v is not None and f.name != "name" and not v > 0:
            raise FieldError(f.name, v, "a positive number (or leave the key out: the value of robot)")


# plant.robot: the robot the plant simulates where it differs from the controller's model
# (``robot``): the keys of Robot, each one given replacing that value for the plant only
# (a payload: --set plant.robot.m=150.8 --set plant.robot.I=30). Built from Robot's fields so
# the two cannot drift apart.
PlantRobot = dataclasses.make_dataclass(
    "PlantRobot", [(f.name, get_type_hints(Robot)[f.name] | None, None) for f in dataclasses.fields(Robot)],
    frozen=True, namespace={"check": _plant_robot_check,
                            "given": lambda self: {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                                                   if getattr(self, f.name) is not None}})


@dataclass(frozen=True)
class Terrain:
    """Soil under the robot: constant, or a grid file (CSV with columns x, y, mu, f_r)."""

    kind: Literal["constant", "grid"] = "constant"
    name: str = ""
    mu: float = 0.895
    f_r: float = 0.1
    file: str = ""                  # grid CSV, relative to the terrain YAML's folder
    scale_mu: float = 1.0           # multiplies the soil everywhere (robustness sweeps)
    scale_f_r: float = 1.0

    def check(self) -> None:
        if self.kind == "constant" and not (self.mu >= 0 and self.f_r >= 0):
            raise FieldError("mu" if self.mu < 0 else "f_r", self.mu if self.mu < 0 else self.f_r, "a non-negative number")
        if self.kind == "grid" and not self.file:
            raise FieldError("file", self.file, "the path of a grid CSV (x, y, mu, f_r)")
        positive(self, "scale_mu", "scale_f_r")


@dataclass(frozen=True)
class Plant:
    """The simulated vehicle: the full skid model (docs/physics.md) or the reduced model (10)."""

    model: Literal["full", "reduced"] = "full"
    integrator: Literal["rk4", "euler"] = "rk4"
    max_step_s: float = 0.0005      # sub-step bound; several sub-steps per control period
    sign_eps: float = 0.01          # m/s, regularized sign tanh(v / eps) of the Coulomb terms
    robot: PlantRobot = field(default_factory=PlantRobot)   # where the plant is not the controller's model

    def check(self) -> None:
        positive(self, "max_step_s", "sign_eps")


@dataclass(frozen=True)
class SignalNoise:
    """Measurement error of one signal: Gaussian sigma, plus bounded uniform noise in
    [-peak, peak], plus a constant bias (units of the signal)."""

    sigma: float = 0.0
    peak: float = 0.0
    bias: float = 0.0

    def check(self) -> None:
        if self.sigma < 0 or self.peak < 0:
            raise FieldError("sigma" if self.sigma < 0 else "peak", min(self.sigma, self.peak), "a non-negative number")


@dataclass(frozen=True)
class EstimateSensor:
    """State estimates as the robot's estimator publishes them (pose, body velocities)."""

    rate_hz: float = 0.0        # 0: one set per controller tick
    delay_s: float = 0.0        # age of every estimate when it is published
    jitter_s: float = 0.0       # extra age, uniform in [0, jitter_s]
    dropout: float = 0.0        # probability that a set is lost
    X: SignalNoise = field(default_factory=SignalNoise)
    Y: SignalNoise = field(default_factory=SignalNoise)
    theta: SignalNoise = field(default_factory=SignalNoise)
    vx: SignalNoise = field(default_factory=SignalNoise)
    vy: SignalNoise = field(default_factory=SignalNoise)
    w: SignalNoise = field(default_factory=SignalNoise)

    def check(self) -> None:
        if self.rate_hz < 0 or self.delay_s < 0 or self.jitter_s < 0:
            bad = next(k for k in ("rate_hz", "delay_s", "jitter_s") if getattr(self, k) < 0)
            raise FieldError(bad, getattr(self, bad), "a non-negative number")
        if not 0 <= self.dropout < 1:
            raise FieldError("dropout", self.dropout, "a probability in [0, 1)")


@dataclass(frozen=True)
class Gps:
    rate_hz: float = 10.0
    delay_s: float = 0.1
    noise: SignalNoise = field(default_factory=lambda: SignalNoise(sigma=0.05))
    dropout: float = 0.0

    def check(self) -> None:
        positive(self, "rate_hz")


@dataclass(frozen=True)
class Gyro:
    """Yaw rate at the controller rate."""

    noise: SignalNoise = field(default_factory=lambda: SignalNoise(sigma=0.005))


@dataclass(frozen=True)
class Wheels:
    """Wheel speeds (rad/s) from the drives, per side, at the controller rate."""

    noise: SignalNoise = field(default_factory=lambda: SignalNoise(sigma=0.02))


@dataclass(frozen=True)
class Sensors:
    """What the robot measures: state estimates, or (``controller.input: raw``) raw GPS, gyro and
    wheel speeds."""

    seed: int = 0
    estimates: EstimateSensor = field(default_factory=EstimateSensor)
    gps: Gps = field(default_factory=Gps)
    gyro: Gyro = field(default_factory=Gyro)
    wheels: Wheels = field(default_factory=Wheels)


EVENT_KINDS = ("delay", "noise", "freeze", "bus_drop", "corrupt", "replay", "motor_fail", "soil_patch", "estop")


@dataclass(frozen=True)
class Event:
    """A scripted change at ``at_s`` (plant time), lasting ``duration_s`` (0: to the end).

    - delay: estimates age ``delay_s``; noise: position noise ``sigma``/``peak`` (m);
    - freeze: estimates stop changing (the estimator hangs but keeps publishing);
    - bus_drop: nothing is sent or received by the simulator;
    - corrupt: a ``fraction`` of the simulator's frames get a flipped bit;
    - replay: the simulator re-sends old torque frames to the drives (must not feed the watchdog);
    - motor_fail: motor ``motor`` (1 FL, 2 FR, 3 RR, 4 RL) produces ``gain`` x its torque;
    - soil_patch: soil ``mu``, ``f_r`` within ``radius`` of ``center``;
    - estop: the emergency stop frame is sent.
    """

    at_s: float = 0.0
    kind: Literal[EVENT_KINDS] = "delay"
    duration_s: float = 0.0
    delay_s: float = 0.0
    sigma: float = 0.0
    peak: float = 0.0
    fraction: float = 1.0
    motor: int = 1
    gain: float = 0.0
    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0
    mu: float = 0.0
    f_r: float = 0.0

    def check(self) -> None:
        if self.at_s < 0 or self.duration_s < 0:
            raise FieldError("at_s" if self.at_s < 0 else "duration_s", min(self.at_s, self.duration_s), "a time >= 0 s")
        if self.kind == "motor_fail" and self.motor not in (1, 2, 3, 4):
            raise FieldError("motor", self.motor, "a motor number 1 (FL), 2 (FR), 3 (RR) or 4 (RL)")
        if self.kind == "soil_patch":
            positive(self, "radius")
        if not 0 < self.fraction <= 1:
            raise FieldError("fraction", self.fraction, "a fraction in (0, 1]")

    def active(self, t: float) -> bool:
        return t >= self.at_s and (self.duration_s == 0 or t < self.at_s + self.duration_s)


@dataclass(frozen=True)
class Firmware:
    """The simulator of the drives and sensors (`firmware-sim`)."""

    watchdog_s: float = 0.05         # no valid fresh command for this long: drives to zero torque
    drive_status_hz: float = 50.0
    lockstep_timeout_s: float = 1.0  # lock-step: wait this long for a tick's commands
    lockstep_spin_us: int = 300      # lock-step: poll this long for the answer before sleeping in recv

    def check(self) -> None:
        positive(self, "watchdog_s", "drive_status_hz", "lockstep_timeout_s")
        if self.lockstep_spin_us < 0:
            raise FieldError("lockstep_spin_us", self.lockstep_spin_us, "a time in microseconds >= 0 (0: off)")


@dataclass(frozen=True)
class SimScenario(Scenario):
    """A scenario with the simulator's sections: what the plant, the sensors and the drives are."""

    SECTIONS: ClassVar[tuple[str, ...]] = Scenario.SECTIONS + ("terrain", "plant", "sensors", "firmware")
    SECTION_PATHS: ClassVar[dict[str, str]] = {"terrain": "file"}

    terrain: Terrain = field(default_factory=Terrain)
    plant: Plant = field(default_factory=Plant)
    sensors: Sensors = field(default_factory=Sensors)
    events: tuple[Event, ...] = ()
    firmware: Firmware = field(default_factory=Firmware)
    # Expected end of a fault scenario (checked by the HIL suite): controller state and fault.
    expect: dict = field(default_factory=dict, hash=False)

    @property
    def plant_robot(self) -> Robot:
        """The robot the plant simulates: ``robot`` with ``plant.robot``'s keys replaced."""
        return replace(self.robot, **self.plant.robot.given())

    def log_terrain(self):
        """The soil, for the flight records' terrain attachment (rtctl.flightlog.run_attachments)."""
        from .terrain import make_terrain
        return make_terrain(self.terrain)

    def models(self) -> dict:
        """Both robots, for summaries and log metadata: the controller's model and the plant."""
        return {**super().models(), "plant_robot": to_plain(self.plant_robot)}

    def validate(self, sources: Sources) -> "SimScenario":
        scenario = super().validate(sources)
        if scenario.terrain.kind == "grid":
            from .terrain import load_grid
            try:
                load_grid(scenario.terrain.file)
            except (OSError, ValueError) as exc:
                raise ConfigError(f"{sources.of('terrain')}: terrain.file: {scenario.terrain.file!r}: "
                                  f"expected a readable grid CSV ({exc})") from None
        return scenario


def load_scenario(path, overrides=()) -> SimScenario:
    """A scenario file with the simulator's sections (rtctl.config.load_scenario into SimScenario)."""
    from rtctl.config import load_scenario as load
    return load(path, overrides, cls=SimScenario)
