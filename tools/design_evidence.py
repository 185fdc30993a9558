"""The measurements behind the controller's design choices, as markdown tables for the README.

1. eta2 source (yaw rate or lateral velocity) x terrain compensation velocities (measured or
   constrained), on the paper scenario (reference terrain) and on constant exact soil;
2. the loop rate sweep that chose the default rate;
3. what the CAN codec's quantization does: `rtctl sim --wire` (= a lock-step bus run) against
   the unquantized run, RMS and the largest distance between the two paths of D over 16 s.

Run: .venv/bin/python tools/design_evidence.py
"""
from __future__ import annotations

import math
from pathlib import Path

from firmware_sim.config import load_scenario
from firmware_sim.sim import simulate

SC = Path(__file__).resolve().parent.parent / "config" / "scenarios"


def row(r):
    if r.diverged:
        return f"diverged at t = {r.ticks / r.rate_hz:.1f} s | - | -"
    return f"{r.rms_error_m * 100:.1f} | {r.max_error_m * 100:.1f} | {r.peak_motor_torque_nm:.0f}"


def main():
    print("| eta2 from | compensation on | soil | RMS (cm) | max (cm) | peak motor torque (N m) |")
    print("|---|---|---|---|---|---|")
    for eta2 in ("yaw_rate", "lateral_velocity"):
        for comp in ("measured", "constrained"):
            for name, soil in (("paper", "reference terrain"), ("paper-constant", "constant = estimates")):
                sc = load_scenario(SC / f"{name}.yaml", [f"controller.eta2_source={eta2}", f"controller.compensation={comp}"])
                print(f"| {eta2} | {comp} | {soil} | {row(simulate(sc))} |")
    print()
    print("| rate (Hz) | RMS (cm) | max (cm) | peak motor torque (N m) |")
    print("|---|---|---|---|")
    for rate in (100, 200, 500, 1000, 2000):
        sc = load_scenario(SC / "paper.yaml", [f"controller.rate_hz={rate}"])
        print(f"| {rate} | {row(simulate(sc))} |")
    print()
    print("| scenario (16 s) | RMS plain (cm) | RMS wire (cm) | max path difference (mm) |")
    print("|---|---|---|---|")
    for name in ("paper-constant", "paper"):
        sc = load_scenario(SC / f"{name}.yaml", ["duration_s=16"])
        plain, wire = simulate(sc, keep_path=True), simulate(sc, keep_path=True, wire=True)
        diff = max(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(plain.path, wire.path))
        print(f"| {name} | {plain.rms_error_m * 100:.2f} | {wire.rms_error_m * 100:.2f} | {diff * 1000:.1f} |")


if __name__ == "__main__":
    main()
