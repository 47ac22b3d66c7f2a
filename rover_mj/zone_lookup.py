"""Compiled zone lookup for the hot loop: (mu, beta, zone) under every rover at once.

:class:`ZoneLookup` packs a :class:`~rover_mj.terrain.TerrainMap` into flat arrays
once; :meth:`ZoneLookup.lookup_into` then runs one compiled loop over the rovers:
zones are tried from the last to the first (painter's rule: the last zone in the
file that contains the point wins), each behind a bounding-box test; polygons
and rectangles by half-open ray casting towards +x, circles by d^2 <= r^2; no
zone -> the default (index 0), also for a non-finite position. It agrees with
``TerrainMap.lookup`` everywhere off the (measure-zero) borders (tests/test_zone_lookup.py).
"""

from __future__ import annotations

import numpy as np

from .laws._jit import njit
from .terrain import TerrainMap


@njit
def _lookup(xy: np.ndarray, shape: np.ndarray, bbox: np.ndarray, circle: np.ndarray,
            edge_start: np.ndarray, edges: np.ndarray, mu_z: np.ndarray, beta_z: np.ndarray,
            mu_out: np.ndarray, beta_out: np.ndarray, zone_out: np.ndarray) -> None:
    nz = shape.shape[0]
    for i in range(xy.shape[0]):
        px, py = xy[i, 0], xy[i, 1]
        hit = 0
        for z in range(nz - 1, -1, -1):  # painter's rule: the last zone wins
            if not (bbox[z, 0] <= px <= bbox[z, 2] and bbox[z, 1] <= py <= bbox[z, 3]):
                continue
            if shape[z] == 1:  # circle
                dx, dy = px - circle[z, 0], py - circle[z, 1]
                inside = dx * dx + dy * dy <= circle[z, 2] * circle[z, 2]
            else:  # polygon: half-open ray casting towards +x
                inside = False
                for k in range(edge_start[z], edge_start[z + 1]):
                    x1, y1, x2, y2 = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
                    if (y1 > py) != (y2 > py):
                        if px < x1 + (py - y1) * (x2 - x1) / (y2 - y1):
                            inside = not inside
            if inside:
                hit = z + 1
                break
        zone_out[i] = hit
        mu_out[i] = mu_z[hit]
        beta_out[i] = beta_z[hit]


class ZoneLookup:
    """A terrain map packed for the compiled lookup."""

    def __init__(self, terrain: TerrainMap) -> None:
        zones = terrain.zones
        nz = len(zones)
        self.shape = np.zeros(nz, dtype=np.int64)
        self.bbox = np.zeros((nz, 4))
        self.circle = np.zeros((nz, 3))
        starts, edges = [0], []
        for z, zone in enumerate(zones):
            self.bbox[z] = zone.bounds_m()
            if zone.shape == "circle":
                self.shape[z] = 1
                self.circle[z] = (*zone.center_m, zone.radius_m)
            else:
                v = np.asarray(zone.vertices_m, dtype=float)
                edges.append(np.c_[v, np.roll(v, -1, axis=0)])
            starts.append(starts[-1] + (0 if zone.shape == "circle" else len(zone.vertices_m)))
        self.edge_start = np.asarray(starts, dtype=np.int64)
        self.edges = np.concatenate(edges) if edges else np.zeros((0, 4))
        self.mu = np.array([terrain.default.mu] + [z.mu for z in zones])
        self.beta = np.array([terrain.default.beta_s_per_m] + [z.beta_s_per_m for z in zones])

    def lookup_into(self, xy_m: np.ndarray, mu_out: np.ndarray, beta_out: np.ndarray,
                    zone_out: np.ndarray) -> None:
        """(N, 2) positions -> mu (N,), beta (N,), zone index (N,) into the given arrays."""
        _lookup(xy_m, self.shape, self.bbox, self.circle, self.edge_start, self.edges, self.mu,
                self.beta, mu_out, beta_out, zone_out)
