# The operator presses the e-stop at 10 s (the simulator sends the EStop frame).
name: fault-estop
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: estop, at_s: 10.0}
# The drives latch zero torque; the controller must stop and report why.
expect: {state: STOPPED, fault: ESTOP}
