# A mud patch on the path: mu 0.5, f_r 0.25 within 2.5 m of (11.5, 11.3) (the path crosses it from t = 10 to 13 s).
name: fault-soil-patch
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: soil_patch, at_s: 0.0, center: [11.5, 11.3], radius: 2.5, mu: 0.5, f_r: 0.25}
# The soil estimates stay mu_hat = 0.895, f_r_hat = 0.1: the mismatch is a disturbance that
# the robust stabilizer rejects (the paper's varying-soil claim); the bound is the measured
# error + margin.
expect:
  state: RUNNING
  max_error_m: 0.6   # lock-step HIL with rtctl run: 0.47 m, torques below the 250 N m side limit
