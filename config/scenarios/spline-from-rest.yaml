# A start from rest (the eta1 = 0 singularity) on a spline, constant soil.
name: spline-from-rest
duration_s: 30.0
settle_s: 10.0
robot: ../robot/atrv2.yaml
controller: ../controller/paper.yaml
trajectory: ../trajectories/spline.yaml
terrain: ../terrain/constant.yaml
initial: {X: 0.0, Y: 0.0, theta_deg: 0.0, vx: 0.0, vy: 0.0, w: 0.0}
