# Section 5 of the paper, exactly: full skid plant on the reference terrain.
name: paper
duration_s: 50.0
settle_s: 10.0
# The paper's trajectory exceeds the ATRV-2's 2 m/s after t = 40.8 s (5 m/s at 50 s);
# the plant models no speed cap, so it is run as published, with a warning.
speed_check: warn
robot: ../robot/atrv2.yaml
controller: ../controller/paper.yaml
trajectory: ../trajectories/paper.yaml
terrain: ../terrain/reference.yaml
plant:
  model: full
  integrator: rk4
  max_step_s: 0.0005
  sign_eps: 0.01
initial:            # origin, 10 deg, vx = vy = 0.5 m/s, w = -2.2 rad/s, xi = 0
  X: 0.0
  Y: 0.0
  theta_deg: 10.0
  vx: 0.5
  vy: 0.5
  w: -2.2
  xi: 0.0
