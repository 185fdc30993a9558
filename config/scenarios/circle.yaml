name: circle
duration_s: 40.0
settle_s: 10.0
robot: ../robot/atrv2.yaml
controller: ../controller/paper.yaml
trajectory: ../trajectories/circle.yaml
terrain: ../terrain/reference.yaml
initial: {X: 24.82, Y: 20.0, theta_deg: 0.0, vx: 0.0, vy: 0.0, w: 0.0}
