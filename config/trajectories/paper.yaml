# Section 5: z_d1 = t, z_d2 = -0.002 t^3 + 0.1 t^2 + 0.1 t, t in [0, 50] s.
kind: polynomial
name: paper
x: [0.0, 1.0]
y: [0.0, 0.1, 0.1, -0.002]
t_end: 50.0
