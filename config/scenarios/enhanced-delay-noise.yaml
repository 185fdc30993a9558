# Issue 6: the paper scenario with a 60 ms old estimate and 10 cm peak position noise
# (uniform in [-0.1, 0.1] m on X and on Y), the enhanced variant.
name: enhanced-delay-noise
duration_s: 50.0
settle_s: 10.0
speed_check: warn     # the paper's trajectory reaches 5 m/s at t = 50 s
robot: ../robot/atrv2.yaml
controller: {include: ../controller/paper.yaml, variant: enhanced}
trajectory: ../trajectories/paper.yaml
terrain: ../terrain/reference.yaml
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
sensors:
  seed: 0
  estimates:
    delay_s: 0.06
    X: {peak: 0.1}
    Y: {peak: 0.1}
