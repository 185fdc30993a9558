"""Benchmark of the core: one controller tick, and the in-process closed loop.

Prints, on this machine:
- the controller step (one tick of the law, robust stabilizer) median and p99 in microseconds,
  over states taken from a real run of the paper scenario;
- the paper scenario at 1 kHz as a real-time factor (median of several runs);
- the same closed loop written the way a user would with scipy.integrate.solve_ivp (RK45,
  controller held between ticks), as a real-time factor and the ratio, measured in this run.

Run: .venv/bin/python tools/bench_core.py [--repeat N] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

from firmware_sim.config import load_scenario
from firmware_sim.sim import build, simulate

PAPER = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "paper.yaml"


def percentile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q / 100 * len(xs)))]


def bench_step(scenario, n=20000):
    ctrl, plant, _, _ = build(scenario)
    ctrl = ctrl.law  # the paper's law itself: one tick of (12), (18), (22)
    T = scenario.controller.period
    states = []
    for k in range(n):
        x = plant.full_state()
        states.append((k * T, x))
        plant.step(ctrl.step(k * T, *x).motor_torque, T)
    ctrl.reset()
    clock = time.perf_counter_ns
    samples = []
    step = ctrl.step
    for t, x in states:
        t0 = clock()
        step(t, *x)
        samples.append(clock() - t0)
    return [s / 1000 for s in samples]


def bench_loop(scenario, repeat):
    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = simulate(scenario)
        walls.append(time.perf_counter() - t0)
    return walls, r


def solve_ivp_loop(scenario, duration):
    """The closed loop as a user would write it with SciPy: solve_ivp between ticks."""
    from scipy.integrate import solve_ivp

    ctrl, plant, traj, _ = build(scenario)
    ctrl = ctrl.law
    T = scenario.controller.period
    x = list(plant.full_state())
    d0 = scenario.controller.d0
    e = 0.0
    for k in range(int(round(duration / T))):
        t = k * T
        out = ctrl.step(t, *x)
        tl, tr = plant.saturate(out.motor_torque)
        mu, fr, _ = plant.terrain.soil(x[0], x[1])
        sol = solve_ivp(lambda _t, y: plant._deriv(y, tl, tr, mu, fr), (t, t + T), x, method="RK45",
                        rtol=1e-6, atol=1e-9)
        x = sol.y[:, -1].tolist()
        e = math.hypot(out.ref[0] - (x[0] + d0 * math.cos(x[2])), out.ref[1] - (x[1] + d0 * math.sin(x[2])))
    return e


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--peer-seconds", type=float, default=10.0,
                    help="simulated seconds for the solve_ivp peer (it is slow; the factor is per second)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    sc = load_scenario(PAPER, ["controller.rate_hz=1000"])
    step_us = bench_step(sc)
    walls, result = bench_loop(sc, args.repeat)
    wall = statistics.median(walls)
    peer_sc = load_scenario(PAPER, ["controller.rate_hz=1000", f"duration_s={args.peer_seconds}", "settle_s=0"])
    t0 = time.perf_counter()
    solve_ivp_loop(peer_sc, args.peer_seconds)
    peer_wall = time.perf_counter() - t0
    ours_rtf = sc.duration_s / wall
    peer_rtf = args.peer_seconds / peer_wall
    res = {
        "controller_step_us_p50": statistics.median(step_us),
        "controller_step_us_p99": percentile(step_us, 99),
        "paper_1khz_wall_s_median": wall,
        "paper_1khz_realtime_factor": ours_rtf,
        "solve_ivp_realtime_factor": peer_rtf,
        "speedup_vs_solve_ivp": ours_rtf / peer_rtf,
        "paper_rms_error_m": result.rms_error_m,
    }
    if args.json:
        print(json.dumps(res))
        return
    print(f"controller step (robust, 1 kHz):   p50 {res['controller_step_us_p50']:.1f} us   p99 {res['controller_step_us_p99']:.1f} us")
    print(f"paper scenario 50 s at 1 kHz:      {wall:.2f} s wall (median of {args.repeat}) = {ours_rtf:.1f}x real time")
    print(f"same loop with solve_ivp (RK45):   {peer_rtf:.2f}x real time ({args.peer_seconds:g} s simulated)")
    print(f"ratio ours / solve_ivp:            {res['speedup_vs_solve_ivp']:.0f}x")


if __name__ == "__main__":
    main()
