# Motor 1 (front-left) stops producing torque at 10 s and stays dead.
name: fault-motor-fail
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: motor_fail, at_s: 10.0, motor: 1, gain: 0.0}
# Survivable by design: the left side keeps its rear motor (125 N m). The robust stabilizer's
# integrators treat the lost thrust as a disturbance and raise the left command until the live
# motor delivers it. Measured after the failure: left command <= 103 N m, i.e. <= 52 N m on
# the live motor, far from its limit. The drive reports no fault: it is a broken coupling (the
# motor turns, the wheel does not), not something the drive electronics can see.
expect:
  state: RUNNING
  max_error_m: 0.15   # lock-step HIL with rtctl run: 0.06 m (no fault: 0.11 m)
