"""A terrain map with elevation as a triangle mesh coloured by zone, for the views (the
Rerun recording's 3-D view and the MCAP archive's ``/terrain/map``, docs/log-format.md).

Pure numpy: the sinks draw it, the simulation never uses it.
"""

from __future__ import annotations

import numpy as np

from .terrain import TerrainMap
from .world import KIND_RGBA

#: the mesh's grid has at most this many cells along its longer side
MAX_CELLS = 200


def terrain_bounds_m(terrain: TerrainMap, pad_m: float = 2.0) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) over the zones and the elevation grid, padded (m)."""
    boxes = [terrain.bounds_m()] if terrain.zones else []
    if terrain.elevation is not None:
        boxes += terrain.elevation.boxes_m()
    if not boxes:
        return -10.0, -10.0, 10.0, 10.0
    b = np.array(boxes, dtype=float)
    return (float(b[:, 0].min()) - pad_m, float(b[:, 1].min()) - pad_m,
            float(b[:, 2].max()) + pad_m, float(b[:, 3].max()) + pad_m)


def terrain_mesh(terrain: TerrainMap, max_cells: int = MAX_CELLS,
                 also_m: tuple[float, float, float, float] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ground as a mesh: vertices (V, 3) (m; z the elevation, 0 without one), triangle
    indices (T, 3) and vertex colours (V, 4) in [0, 1] by the zone under each vertex
    (rover_mj.world.KIND_RGBA; obstacles darker). It covers the map (terrain_bounds_m) and
    ``also_m`` (xmin, ymin, xmax, ymax), e.g. where the mission drives."""
    x0, y0, x1, y1 = terrain_bounds_m(terrain)
    if also_m is not None:
        x0, y0 = min(x0, also_m[0]), min(y0, also_m[1])
        x1, y1 = max(x1, also_m[2]), max(y1, also_m[3])
    step = max(x1 - x0, y1 - y0) / max_cells
    xs = np.arange(x0, x1 + 0.5 * step, step)
    ys = np.arange(y0, y1 + 0.5 * step, step)
    xx, yy = np.meshgrid(xs, ys)
    xy = np.c_[xx.ravel(), yy.ravel()]
    z = terrain.elevation.at(xy)[0] if terrain.elevation is not None else np.zeros(len(xy))
    _, _, zone = terrain.lookup(xy)
    zones = (terrain.default, *terrain.zones)
    colors = np.empty((len(xy), 4))
    for i, zn in enumerate(zones):
        rgba = np.array(KIND_RGBA.get(zn.kind, (0.5, 0.5, 0.5, 1.0)), dtype=float)
        if zn.kind == "obstacle":
            rgba[:3] *= 0.6
        colors[zone == i] = rgba
    nx = len(xs)
    cols, rows = np.meshgrid(np.arange(nx - 1), np.arange(len(ys) - 1))
    a = (rows * nx + cols).ravel()
    quads = np.c_[a, a + 1, a + nx + 1, a + nx]
    tris = np.r_[quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]].astype(np.uint32)
    return np.c_[xy, z], tris, colors


__all__ = ["MAX_CELLS", "terrain_bounds_m", "terrain_mesh"]
