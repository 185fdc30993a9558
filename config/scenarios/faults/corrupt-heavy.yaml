# Heavy corruption: 5 % of the simulator's frames get one flipped bit.
name: fault-corrupt-heavy
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: corrupt, at_s: 10.0, fraction: 0.05}
# About 100 rejected estimate frames a second, five times runtime.invalid_limit (20 in 1 s),
# although most sets still get through: the controller must call the estimates invalid.
expect: {state: STOPPED, fault: ESTIMATE_INVALID}
