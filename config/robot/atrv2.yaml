# RWI ATRV-2, data of the paper's section 5 (SI units).
name: ATRV-2
a: 0.37          # m, centre of mass G to front axle
b: 0.55          # m, G to rear axle
t: 0.315         # m, half track (2t = 0.63 m)
r: 0.2           # m, wheel radius
m: 116.0         # kg
I: 20.0          # kg m^2, yaw inertia about G
g: 9.81
motor_torque_limit: 125.0   # N m per motor, two motors per side
top_speed: 2.0              # m/s

