"""Soil under the robot: mu (lateral friction) and f_r (rolling resistance) at a point.

``soil(X, Y)`` returns (mu, f_r, on_terrain). Leaving a grid is not an error: the soil is
held at the nearest edge value and ``on_terrain`` is False, so the caller can log it.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from .config import Terrain as TerrainConfig


class ConstantSoil:
    def __init__(self, mu: float, f_r: float):
        self.mu, self.f_r = mu, f_r

    def soil(self, X: float, Y: float):
        return self.mu, self.f_r, True

    def describe(self) -> dict:
        return {"kind": "constant", "mu": self.mu, "f_r": self.f_r}


class GridSoil:
    """Bilinear interpolation on a regular grid (x fastest)."""

    def __init__(self, xs, ys, mu, f_r, scale_mu=1.0, scale_f_r=1.0):
        self.xs, self.ys = list(xs), list(ys)
        self.x0, self.y0 = self.xs[0], self.ys[0]
        self.dx = (self.xs[-1] - self.x0) / (len(self.xs) - 1)
        self.dy = (self.ys[-1] - self.y0) / (len(self.ys) - 1)
        self.nx, self.ny = len(self.xs), len(self.ys)
        self.mu = [[v * scale_mu for v in row] for row in mu]     # mu[iy][ix]
        self.f_r = [[v * scale_f_r for v in row] for row in f_r]

    def soil(self, X: float, Y: float):
        fx = (X - self.x0) / self.dx
        fy = (Y - self.y0) / self.dy
        inside = 0.0 <= fx <= self.nx - 1 and 0.0 <= fy <= self.ny - 1
        if not inside:
            fx = min(max(fx, 0.0), self.nx - 1.0)
            fy = min(max(fy, 0.0), self.ny - 1.0)
        ix = min(int(fx), self.nx - 2)
        iy = min(int(fy), self.ny - 2)
        sx, sy = fx - ix, fy - iy
        w00, w01, w10, w11 = (1 - sx) * (1 - sy), sx * (1 - sy), (1 - sx) * sy, sx * sy
        m0, m1 = self.mu[iy], self.mu[iy + 1]
        f0, f1 = self.f_r[iy], self.f_r[iy + 1]
        mu = w00 * m0[ix] + w01 * m0[ix + 1] + w10 * m1[ix] + w11 * m1[ix + 1]
        fr = w00 * f0[ix] + w01 * f0[ix + 1] + w10 * f1[ix] + w11 * f1[ix + 1]
        return mu, fr, inside

    def describe(self) -> dict:
        return {"kind": "grid", "x": self.xs, "y": self.ys, "mu": self.mu, "f_r": self.f_r}


def load_grid(path: str | Path):
    """Read a grid CSV with header x,y,mu,f_r covering a full regular grid."""
    rows = []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or set(reader.fieldnames) != {"x", "y", "mu", "f_r"}:
            raise ValueError(f"header must be x,y,mu,f_r, found {reader.fieldnames}")
        for row in reader:
            rows.append(tuple(float(row[k]) for k in ("x", "y", "mu", "f_r")))
    xs = sorted({r[0] for r in rows})
    ys = sorted({r[1] for r in rows})
    if len(xs) < 2 or len(ys) < 2 or len(rows) != len(xs) * len(ys):
        raise ValueError(f"{len(rows)} rows do not make a full grid of {len(xs)} x {len(ys)}")
    for axis in (xs, ys):
        steps = [b - a for a, b in zip(axis, axis[1:])]
        if max(steps) - min(steps) > 1e-9 * max(1.0, abs(max(steps))):
            raise ValueError("grid spacing is not uniform")
    ix = {x: i for i, x in enumerate(xs)}
    iy = {y: i for i, y in enumerate(ys)}
    mu = [[math.nan] * len(xs) for _ in ys]
    fr = [[math.nan] * len(xs) for _ in ys]
    for x, y, m, f in rows:
        mu[iy[y]][ix[x]] = m
        fr[iy[y]][ix[x]] = f
    return xs, ys, mu, fr


def make_terrain(cfg: TerrainConfig):
    if cfg.kind == "constant":
        return ConstantSoil(cfg.mu * cfg.scale_mu, cfg.f_r * cfg.scale_f_r)
    xs, ys, mu, fr = load_grid(cfg.file)
    return GridSoil(xs, ys, mu, fr, cfg.scale_mu, cfg.scale_f_r)
