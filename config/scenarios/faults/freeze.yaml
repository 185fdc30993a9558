# Estimator hangs for 1 s: it keeps publishing its last estimate, measurement time included.
name: fault-freeze
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: freeze, at_s: 10.0, duration_s: 1.0}
# The estimate stops getting newer: after runtime.stale_periods (25 x 2 ms) the controller
# must declare it stale and stop safely.
expect: {state: STOPPED, fault: ESTIMATE_TIMEOUT}
