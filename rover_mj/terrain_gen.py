"""Random terrain maps from a seed (for the 5-rover wedge experiment and sweeps).

``random_map(seed, ...)`` scatters rectangles and circles of difficult and
saturating ground (and optional obstacles) over an area, keeping a corridor
free of obstacles; the same seed always gives the same map. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from .terrain import TerrainMap, terrain_from_dict

EASY = {"name": "easy ground", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07}
KINDS = {"difficult": (0.2, 0.14), "saturating": (0.3, 0.28)}


def random_map(seed: int, area_m: tuple[float, float, float, float] = (-10, -10, 60, 60),
               n_patches: int = 12, n_obstacles: int = 4,
               keep_clear: list[tuple[float, float, float]] | None = None,
               friction_scale: tuple[float, float] = (0.6, 1.0),
               near: np.ndarray | None = None, spread_m: float = 5.0) -> TerrainMap:
    """A reproducible random map.

    Args:
        seed: the random seed.
        area_m: (xmin, ymin, xmax, ymax) where zones are placed (m).
        n_patches: difficult or saturating patches (rectangles and circles).
        n_obstacles: circular obstacles, none within ``keep_clear`` discs.
        keep_clear: discs (x, y, radius) that no obstacle may touch (the fleet's route).
        friction_scale: each patch's (mu, beta) is the kind's value times a uniform draw
            from this range (a saturating patch at full scale may stop a small rover).
        near: (K, 2) points (e.g. the fleet's route): patch centres are drawn around
            random ones of them (within ``spread_m``) instead of over the whole area.
    """
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = area_m
    zones = []
    for i in range(n_patches):
        kind = "difficult" if rng.random() < 0.6 else "saturating"
        mu, beta = KINDS[kind]
        s = rng.uniform(*friction_scale)
        if near is not None and len(near):
            p = near[int(rng.integers(len(near)))]
            c = [float(p[0] + rng.uniform(-spread_m, spread_m)),
                 float(p[1] + rng.uniform(-spread_m, spread_m))]
        else:
            c = [float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))]
        z = {"name": f"{kind} {i}", "kind": kind, "mu": round(mu * s, 4),
             "beta_s_per_m": round(beta * s, 4)}
        if rng.random() < 0.5:
            z |= {"shape": "rectangle", "center_m": c,
                  "size_m": [float(rng.uniform(3, 10)), float(rng.uniform(3, 10))],
                  "angle_deg": float(rng.uniform(0, 180))}
        else:
            z |= {"shape": "circle", "center_m": c, "radius_m": float(rng.uniform(1.5, 5))}
        zones.append(z)
    placed = 0
    tries = 0
    while placed < n_obstacles and tries < 1000:
        tries += 1
        rc = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        r = float(rng.uniform(1.0, 3.0))
        if keep_clear and any(np.hypot(*(rc - k[:2])) < r + k[2] for k in keep_clear):
            continue
        zones.append({"name": f"rock {placed}", "kind": "obstacle", "shape": "circle",
                      "center_m": rc.round(3).tolist(), "radius_m": round(r, 3)})
        placed += 1
    return terrain_from_dict({"name": f"random map (seed {seed})", "default": EASY,
                              "zones": zones}, source=f"<random_map seed={seed}>")
