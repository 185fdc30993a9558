# Light corruption for 4 s: 0.3 % of the simulator's frames get one flipped bit.
name: fault-corrupt
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: corrupt, at_s: 10.0, duration_s: 4.0, fraction: 0.003}
# About 6 estimate frames a second fail their CRC (2000 sent/s), well under the controller's
# invalid limit (runtime.invalid_limit = 20 rejects within 1 s); a lost set is covered by the
# next one 2 ms later. The controller must ride through with undisturbed tracking.
expect:
  state: RUNNING
  max_error_m: 0.15   # lock-step HIL with rtctl run: 0.11 m, as without the fault
