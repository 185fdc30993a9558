# A C2 cubic spline through timed waypoints [t, x, y], starting and ending at rest.
kind: spline
name: s-curve
waypoints:
  - [0.0, 0.18, 0.0]
  - [5.0, 4.0, 0.5]
  - [10.0, 10.0, 3.0]
  - [15.0, 15.0, 8.0]
  - [20.0, 18.0, 14.0]
  - [25.0, 24.0, 17.0]
  - [30.0, 28.0, 17.5]
start_velocity: [0.0, 0.0]
end_velocity: [0.0, 0.0]
