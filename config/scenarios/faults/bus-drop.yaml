# Nothing on the bus for 0.5 s (a connector pulled and pushed back): no estimates, no commands.
name: fault-bus-drop
duration_s: 14.0       # the paper path stays under the 2 m/s top speed until t = 14.1 s
settle_s: 7.0          # the start transient is over by then (D error < 6 cm); faults begin at 10 s
robot: ../../robot/atrv2.yaml
controller: ../../controller/paper.yaml
trajectory: ../../trajectories/paper.yaml
terrain: ../../terrain/reference.yaml
plant: {model: full, integrator: rk4, max_step_s: 0.0005, sign_eps: 0.01}
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
events:
  - {kind: bus_drop, at_s: 10.0, duration_s: 0.5}
# The controller sees no estimate for 0.5 s (10 x its 50 ms stale limit) and stops; the drives
# trip their watchdog after 50 ms on their side. (Lock-step: Sync still runs, being the
# simulation's clock, so the controller's time advances and it sees the same silence.)
expect: {state: STOPPED, fault: ESTIMATE_TIMEOUT}
