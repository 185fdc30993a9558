# A stuck gateway for 1 s: the drives get re-sent copies of the last valid torque frames instead of new ones.
name: fault-replay
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: replay, at_s: 10.0, duration_s: 1.0}
# The copies repeat their alive counters and are rejected, so they cannot feed the drive
# watchdog: it trips 50 ms later (DriveStatus.Watchdog = 1, zero torque). The controller
# must notice from DriveStatus and stop.
expect: {state: STOPPED, fault: DRIVE_WATCHDOG}
