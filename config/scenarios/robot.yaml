# The controller on the real ATRV-2: SocketCAN can0, the enhanced variant, real-time settings.
# Start it with deploy/rtctl.service, or by hand: rtctl run robot; then rtctl op arm, rtctl op start
name: robot
duration_s: 50.0
settle_s: 10.0
speed_check: warn
robot: ../robot/atrv2.yaml
controller: {include: ../controller/paper.yaml, variant: enhanced}
trajectory: {include: ../trajectories/paper.yaml, anchor: start_pose}   # begins where START finds the robot
initial: {X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.0, vy: 0.0, w: 0.0}
bus: {interface: socketcan, channel: can0, bitrate: 1000000}
runtime:
  start: operator            # DISARMED until rtctl op arm, rtctl op start (also after a restart)
  sched_priority: 80
  cpu: 1
  mlockall: true
  dma_latency: true
  spin_us: 200               # sleep to 200 us before each deadline, then spin: on time to ~2 us at p99
  stale_periods: 50          # 100 ms at 500 Hz without a newer estimate: stop
  max_age_s: 0.3             # an estimate older than this: stop
  max_tracking_error_m: 1.0
  safe_stop: ramp            # a controlled deceleration rather than a torque step
  ramp_s: 0.5
