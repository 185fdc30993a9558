"""The cases of issue 12 (a plant that is not the model), each run with the anti-windup on and off.

    .venv/bin/python tools/robustness_cases.py [--workers N] [--only TEXT ...] [KEY=VALUE ...]

Paper scenario (reference terrain, 500 Hz), error of D after 10 s, every case in one run of this
script so the two columns compare like with like; KEY=VALUE are extra overrides for every case.
Prints a markdown table: RMS / max (cm) or "diverges", the share of saturated ticks, and the
slow torque activity (torque_hp_rms_nm, N m).
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

E = ["controller.variant=enhanced"]
NOISE = ["sensors.estimates.X.peak=0.1", "sensors.estimates.Y.peak=0.1"]
PAYLOAD = ["plant.robot.m=150.8", "plant.robot.I=30"]


def delay(s: float) -> list[str]:
    return [f"sensors.estimates.delay_s={s}"]


def seed(k: int) -> list[str]:
    return [f"sensors.seed={k}"]


CASES = {
    "paper, mu_hat half the soil": ["controller.mu_hat=0.4475"],
    "enhanced, mu_hat half the soil": [*E, "controller.mu_hat=0.4475"],
    **{f"enhanced, mu_hat x1.5, 60 ms + 10 cm, seed {k}": [*E, "controller.mu_hat=1.3425", *delay(0.06), *NOISE, *seed(k)]
       for k in range(3)},
    "paper, payload (m x1.3, I x1.5)": PAYLOAD,
    "enhanced, payload (m x1.3, I x1.5)": [*E, *PAYLOAD],
    **{f"paper, 10 cm noise, seed {k}": [*NOISE, *seed(k)] for k in range(5)},
    **{f"enhanced, 150 ms + 10 cm, seed {k}": [*E, *delay(0.15), *NOISE, *seed(k)] for k in range(5)},
    "enhanced, exact estimates": E,
    "enhanced, 40 ms": [*E, *delay(0.04)],
    "enhanced, 60 ms + 10 cm (enhanced-delay-noise)": [*E, *delay(0.06), *NOISE],
    "enhanced, 150 ms (enhanced-delay-150)": [*E, *delay(0.15)],
}


def run(job):
    name, overrides = job
    from firmware_sim.config import load_scenario
    from rtctl.resources import scenario_file
    from firmware_sim.sim import simulate
    r = simulate(load_scenario(scenario_file("paper"), overrides))
    return name, r


def cell(r) -> str:
    if r.diverged:
        return "diverges"
    return f"{100 * r.rms_error_m:.2f} / {100 * r.max_error_m:.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", nargs="*", default=[], help="cases whose name contains one of these")
    ap.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    args = ap.parse_args()
    cases = [(k, v) for k, v in CASES.items() if not args.only or any(o in k for o in args.only)]
    jobs = [(f"{k}|{aw}", [*v, f"controller.anti_windup={aw}", *args.overrides])
            for k, v in cases for aw in ("true", "false")]
    with cf.ProcessPoolExecutor(args.workers) as pool:
        res = dict(pool.map(run, jobs))
    print("| case | RMS / max (cm) | saturated | torque_hp_rms_nm | anti_windup=false: RMS / max (cm) |")
    print("|---|---:|---:|---:|---:|")
    for k, _ in cases:
        on, off = res[f"{k}|true"], res[f"{k}|false"]
        print(f"| {k} | {cell(on)} | {100 * on.saturation_fraction:.1f} % | {on.torque_hp_rms_nm:.1f} | {cell(off)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
