# Issue 6: the paper scenario with a 150 ms old estimate, the enhanced variant.
name: enhanced-delay-150
duration_s: 50.0
settle_s: 10.0
speed_check: warn
robot: ../robot/atrv2.yaml
controller: {include: ../controller/paper.yaml, variant: enhanced}
trajectory: ../trajectories/paper.yaml
terrain: ../terrain/reference.yaml
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
sensors:
  estimates: {delay_s: 0.15}
