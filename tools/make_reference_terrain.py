"""Write config/terrain/reference-grid.csv: the reference terrain on a 1 m grid.

mu(X, Y) = 0.8 + 0.15 sin(X/8) cos(Y/11), f_r(X, Y) = 0.1 + 0.05 cos(X/6 + Y/9) on the
paper's 50 m square (X, Y in [0, 50]). Run: python tools/make_reference_terrain.py
"""
import math
from pathlib import Path

out = Path(__file__).resolve().parent.parent / "config" / "terrain" / "reference-grid.csv"
lines = ["x,y,mu,f_r"]
for iy in range(51):
    for ix in range(51):
        x, y = float(ix), float(iy)
        mu = 0.8 + 0.15 * math.sin(x / 8) * math.cos(y / 11)
        fr = 0.1 + 0.05 * math.cos(x / 6 + y / 9)
        lines.append(f"{x:g},{y:g},{mu:.6f},{fr:.6f}")
out.write_text("\n".join(lines) + "\n")
print(f"wrote {out} ({len(lines) - 1} points)")
