# Position noise burst: +-10 cm uniform (the paper's peak noise) plus 2 cm sigma on X and Y for 2 s.
name: fault-noise-burst
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: noise, at_s: 10.0, duration_s: 2.0, peak: 0.1, sigma: 0.02}
# The frames stay valid (the noise is in the values, not on the wire): nothing to detect, the
# paper's claim is that tracking stays satisfactory; the bound is the measured error + margin.
expect:
  state: RUNNING
  max_error_m: 0.2   # lock-step HIL with rtctl run: 0.10 m (no noise: 0.11 m)
