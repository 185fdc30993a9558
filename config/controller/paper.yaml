# The paper's controller: static feedback (12), dynamic extension (18), robust stabilizer (22).
variant: paper
d0: 0.18               # m, point D; operative constraint vy + d0 w = 0
rate_hz: 500           # from the rate sweep (README): within 3 % of 1 kHz, half the load
stabilizer: robust     # robust = (22), linear = (19)
robust:                # section 5
  p1: 9.0
  p2: 5.0
  alpha: 1.5
  wn1: 1.5
  zeta1: 0.8
  wn2: 1.0
  zeta2: 1.0
  kv: 65.0
  kp: 97.5             # 1.5 kv
linear:                # (19): triple pole at -3 (the paper gives no values)
  ka: 9.0
  kv: 27.0
  kp: 27.0
mu_hat: 0.895          # constant soil estimates of section 5
f_r_hat: 0.1
sign_eps: 0.01         # m/s, regularized sign in the terrain compensation
eta2_source: yaw_rate  # eta2 = -d0 w; see README
compensation: measured # terrain compensation on the measured body velocities; see README
eta1_min: 0.2          # m/s, regularization of 1/eta1 near standstill
anti_windup: true
