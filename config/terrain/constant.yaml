# Uniform soil equal to the controller's estimates.
kind: constant
name: constant
mu: 0.895
f_r: 0.1
