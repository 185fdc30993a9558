# Estimate latency steps from 0 to 600 ms and stays there (a congested estimator link).
name: fault-delay-stale
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: delay, at_s: 10.0, delay_s: 0.6}
# Stale by both of the controller's rules: the step leaves a 600 ms gap without a newer
# estimate (runtime.stale_periods = 25 x 2 ms), and every later estimate is older than
# runtime.max_age_s = 0.5 s.
expect: {state: STOPPED, fault: ESTIMATE_TIMEOUT}
