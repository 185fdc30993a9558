# Estimate latency steps from 0 to 30 ms for 4 s (the paper: tracking stays satisfactory up to 60 ms).
name: fault-delay-step
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: delay, at_s: 10.0, delay_s: 0.03, duration_s: 4.0}
# 30 ms is below the stale limit (runtime.stale_periods = 25 x 2 ms = 50 ms), including the
# 30 ms gap in estimates at the step itself: the controller must ride through.
expect:
  state: RUNNING
  max_error_m: 0.5   # lock-step HIL with rtctl run: 0.39 m (in-process, constant 30 ms delay: 0.39 m; no delay: 0.11 m)
