# The paper scenario on constant soil equal to the controller's estimates.
name: paper-constant
duration_s: 50.0
settle_s: 10.0
# The paper's trajectory exceeds the ATRV-2's 2 m/s after t = 40.8 s (5 m/s at 50 s);
# the plant models no speed cap, so it is run as published, with a warning.
speed_check: warn
robot: ../robot/atrv2.yaml
controller: ../controller/paper.yaml
trajectory: ../trajectories/paper.yaml
terrain: ../terrain/constant.yaml
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}
