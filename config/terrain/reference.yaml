# The paper's 50 m square: mu = 0.8 + 0.15 sin(X/8) cos(Y/11), f_r = 0.1 + 0.05 cos(X/6 + Y/9),
# sampled on a 1 m grid (tools/make_reference_terrain.py writes the CSV).
kind: grid
name: reference
file: reference-grid.csv
