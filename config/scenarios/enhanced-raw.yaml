# Issue 6: from raw sensors -- GPS fixes at 10 Hz, 100 ms old, 5 cm noise; a gyro and the
# wheel speeds at the loop rate -- fused by the controller, the enhanced variant.
name: enhanced-raw
duration_s: 50.0
settle_s: 10.0
speed_check: warn
robot: ../robot/atrv2.yaml
controller: {include: ../controller/paper.yaml, variant: enhanced, input: raw}
trajectory: ../trajectories/paper.yaml
terrain: ../terrain/reference.yaml
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
sensors:
  gps: {rate_hz: 10.0, delay_s: 0.1, noise: {sigma: 0.05}}
  gyro: {noise: {sigma: 0.005}}
  wheels: {noise: {sigma: 0.02}}
