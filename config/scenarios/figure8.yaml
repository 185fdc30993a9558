name: figure8
duration_s: 80.0
settle_s: 10.0
robot: ../robot/atrv2.yaml
controller: ../controller/paper.yaml
trajectory: ../trajectories/figure8.yaml
terrain: ../terrain/reference.yaml
initial: {X: 24.82, Y: 25.0, theta_deg: 35.0, vx: 0.0, vy: 0.0, w: 0.0}
