"""Elevation of a terrain map (docs/terrain-maps.md, "Elevation"): ramps and a height grid.

A map's ``[elevation]`` gives the ground height h(x, y) (m) as the sum of

* **ramps** (``[[elevation.ramps]]``): each rises at a constant grade theta across a strip
  of horizontal run L, towards ``uphill_deg``, from the foot line through ``start_m``, and
  keeps its top height beyond it: h = tan(theta) clamp(u, 0, L), u the distance from the
  foot line along the uphill direction. A hill is a ramp up and a ramp down. The height is
  continuous everywhere, its gradient tan(theta) u_hat inside the strip and 0 outside;
* a **grid** (``grid_m`` rows, or a ``.npy`` file): heights at the nodes of a square grid
  of ``cell_m`` from ``origin_m`` (row i at y = y0 + i cell, column j at x = x0 + j cell),
  bilinear inside each cell (exact for a plane), the edge values beyond the grid.

:func:`elevation_kernel` evaluates h and grad h at many points; it is what the plant calls
each step. Zone friction (mu, beta) lies on top, unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .laws._jit import njit_hot

#: the largest grid the loader accepts (nodes): 4 M float64 = 32 MB (docs/terrain-maps.md)
MAX_GRID_NODES = 4_000_000
#: the steepest grade a ramp may have (deg): the point-mass model is a small-angle one
#: (docs/physics.md, "Slopes") and a grade near 90 deg is a wall, not a slope
MAX_GRADE_DEG = 60.0
#: columns of a packed ramp: foot point (x, y), uphill unit vector (x, y), run L, tan(theta)
RAMP_COLS = 6


@dataclass(frozen=True)
class Ramp:
    """A strip that rises at ``grade_deg`` over ``length_m`` towards ``uphill_deg``."""

    name: str
    start_m: tuple[float, float]  # a point on the foot line (m)
    uphill_deg: float  # the direction the ground rises towards (from +X, counter-clockwise)
    length_m: float  # horizontal run (m), > 0
    grade_deg: float  # rise angle (deg), in (-MAX_GRADE_DEG, MAX_GRADE_DEG); < 0 descends

    @property
    def rise_m(self) -> float:
        """Height gained over the strip (m)."""
        return math.tan(math.radians(self.grade_deg)) * self.length_m

    def to_dict(self) -> dict:
        return {"name": self.name, "start_m": list(self.start_m), "uphill_deg": self.uphill_deg,
                "length_m": self.length_m, "grade_deg": self.grade_deg}


@dataclass(frozen=True)
class Elevation:
    """The ground height of a map: ``ramps`` plus an optional ``grid_m`` (ny, nx)."""

    ramps: tuple[Ramp, ...] = ()
    grid_m: np.ndarray | None = None  # (ny, nx) node heights (m)
    cell_m: float = 1.0
    origin_m: tuple[float, float] = (0.0, 0.0)
    grid_file: str = ""  # the .npy the grid came from ("" inline or none)
    _packed: tuple = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        ramps = np.zeros((len(self.ramps), RAMP_COLS))
        for i, r in enumerate(self.ramps):
            a = math.radians(r.uphill_deg)
            ramps[i] = (r.start_m[0], r.start_m[1], math.cos(a), math.sin(a), r.length_m,
                        math.tan(math.radians(r.grade_deg)))
        # a writable copy, whatever the map holds (the loader's grid is read-only): numba
        # types a read-only array apart, and one compiled the whole mission loop a second
        # time for graded maps (~70-100 s, in every fresh environment)
        grid = (np.zeros((0, 0)) if self.grid_m is None
                else np.array(self.grid_m, dtype=np.float64, order="C"))
        meta = np.array([self.origin_m[0], self.origin_m[1], self.cell_m])
        object.__setattr__(self, "_packed", (ramps, grid, meta))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What :func:`elevation_kernel` takes after the points: ramps (R, RAMP_COLS),
        grid (ny, nx) (0 x 0: none), meta (x0, y0, cell)."""
        return self._packed

    def boxes_m(self) -> list[tuple[float, float, float, float]]:
        """(xmin, ymin, xmax, ymax) (m) of each ramp's run, from its foot point to its top
        along the uphill direction, and of the grid: where the elevation is laid out."""
        boxes = []
        for r in self.ramps:
            a = math.radians(r.uphill_deg)
            x1, y1 = r.start_m[0] + r.length_m * math.cos(a), r.start_m[1] + r.length_m * math.sin(a)
            boxes.append((min(r.start_m[0], x1), min(r.start_m[1], y1),
                          max(r.start_m[0], x1), max(r.start_m[1], y1)))
        if self.grid_m is not None:
            ny, nx = self.grid_m.shape
            x0, y0 = self.origin_m
            boxes.append((x0, y0, x0 + (nx - 1) * self.cell_m, y0 + (ny - 1) * self.cell_m))
        return boxes

    def at(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h (N,) and grad h (N, 2) at positions (N, 2) (m)."""
        xy = np.ascontiguousarray(xy_m, dtype=np.float64).reshape(-1, 2)
        h, grad = np.empty(xy.shape[0]), np.empty((xy.shape[0], 2))
        elevation_kernel(xy, *self.arrays(), h, grad)
        return h, grad

    def to_dict(self) -> dict:
        """The file format (the grid inline, wherever it came from: the dict stands alone)."""
        d: dict = {"ramps": [r.to_dict() for r in self.ramps]}
        if self.grid_m is not None:
            d.update(cell_m=self.cell_m, origin_m=list(self.origin_m),
                     grid_m=np.asarray(self.grid_m).tolist())
        return d


@njit_hot
def elevation_kernel(xy: np.ndarray, ramps: np.ndarray, grid: np.ndarray, meta: np.ndarray,
                     h: np.ndarray, grad: np.ndarray) -> None:
    """Ground height h (N,) (m) and its gradient grad h (N, 2) at the points xy (N, 2)."""
    ny, nx = grid.shape[0], grid.shape[1]
    for i in range(xy.shape[0]):
        x, y = xy[i, 0], xy[i, 1]
        hz, gx, gy = 0.0, 0.0, 0.0
        for r in range(ramps.shape[0]):
            # u: distance from the foot line, uphill; h = tan(theta) clamp(u, 0, L)
            u = (x - ramps[r, 0]) * ramps[r, 2] + (y - ramps[r, 1]) * ramps[r, 3]
            t, run = ramps[r, 5], ramps[r, 4]
            if u >= run:
                hz += t * run
            elif u >= 0.0:
                hz += t * u
                gx += t * ramps[r, 2]
                gy += t * ramps[r, 3]
        if ny >= 2 and nx >= 2:
            # bilinear in the cell; beyond the grid, the edge (no slope across it)
            fx, fy = (x - meta[0]) / meta[2], (y - meta[1]) / meta[2]
            inx, iny = 0.0 <= fx <= nx - 1.0, 0.0 <= fy <= ny - 1.0
            fx, fy = min(max(fx, 0.0), nx - 1.0), min(max(fy, 0.0), ny - 1.0)
            j, k = min(int(fx), nx - 2), min(int(fy), ny - 2)
            tx, ty = fx - j, fy - k
            h00, h01 = grid[k, j], grid[k, j + 1]
            h10, h11 = grid[k + 1, j], grid[k + 1, j + 1]
            hz += (h00 * (1.0 - tx) * (1.0 - ty) + h01 * tx * (1.0 - ty)
                   + h10 * (1.0 - tx) * ty + h11 * tx * ty)
            if inx:
                gx += ((h01 - h00) * (1.0 - ty) + (h11 - h10) * ty) / meta[2]
            if iny:
                gy += ((h10 - h00) * (1.0 - tx) + (h11 - h01) * tx) / meta[2]
        h[i], grad[i, 0], grad[i, 1] = hz, gx, gy


@njit_hot
def grade_kernel(grad: np.ndarray, slope: np.ndarray, cos_t: np.ndarray) -> None:
    """From grad h (N, 2): the along-slope gravity direction per unit m g in the plane,
    slope = -grad h / sqrt(1 + |grad h|^2) (|slope| = sin theta), and cos theta =
    1 / sqrt(1 + |grad h|^2), the normal load's share (docs/physics.md, "Slopes")."""
    for i in range(grad.shape[0]):
        c = 1.0 / math.sqrt(1.0 + grad[i, 0] * grad[i, 0] + grad[i, 1] * grad[i, 1])
        slope[i, 0], slope[i, 1] = -grad[i, 0] * c, -grad[i, 1] * c
        cos_t[i] = c


@njit_hot
def normal_load_kernel(xy: np.ndarray, ramps: np.ndarray, grid: np.ndarray, meta: np.ndarray,
                       mu: np.ndarray, beta: np.ndarray, h: np.ndarray, grad: np.ndarray) -> None:
    """Friction under the normal load at points (P, 2): mu and beta (P,) scaled in place by
    cos theta = 1 / sqrt(1 + |grad h|^2) there (a wheel's terrain, docs/slopes.md); ``h``,
    ``grad`` are (P,), (P, 2) scratch."""
    elevation_kernel(xy, ramps, grid, meta, h, grad)
    for i in range(xy.shape[0]):
        c = 1.0 / math.sqrt(1.0 + grad[i, 0] * grad[i, 0] + grad[i, 1] * grad[i, 1])
        mu[i] *= c
        beta[i] *= c


__all__ = ["MAX_GRADE_DEG", "MAX_GRID_NODES", "Elevation", "Ramp", "elevation_kernel",
           "grade_kernel", "normal_load_kernel"]
