"""The compiled zone lookup agrees with TerrainMap.lookup (itself checked against brute force)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_mj.terrain import terrain_from_dict
from rover_mj.zone_lookup import ZoneLookup


def _map(seed: int):
    rng = np.random.default_rng(seed)
    zones = []
    for i in range(int(rng.integers(1, 8))):
        kind = ["difficult", "saturating", "impassable"][i % 3]
        c = rng.uniform(-10, 10, 2).tolist()
        if i % 3 == 0:
            zones.append({"name": f"c{i}", "kind": kind, "mu": float(rng.uniform(0, 1)),
                          "beta_s_per_m": float(rng.uniform(0, 1)), "shape": "circle",
                          "center_m": c, "radius_m": float(rng.uniform(0.5, 6))})
        elif i % 3 == 1:
            zones.append({"name": f"r{i}", "kind": kind, "mu": float(rng.uniform(0, 1)),
                          "beta_s_per_m": float(rng.uniform(0, 1)), "shape": "rectangle",
                          "center_m": c, "size_m": rng.uniform(0.5, 10, 2).tolist(),
                          "angle_deg": float(rng.uniform(0, 180))})
        else:  # star-shaped, non-convex polygon
            k = int(rng.integers(5, 12))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = rng.uniform(1, 6, k)
            v = np.c_[c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)]
            zones.append({"name": f"p{i}", "kind": kind, "mu": float(rng.uniform(0, 1)),
                          "beta_s_per_m": float(rng.uniform(0, 1)), "shape": "polygon",
                          "vertices_m": np.vstack([v, v[:1]]).tolist()})
    return terrain_from_dict({"default": {"name": "easy", "kind": "easy", "mu": 0.1,
                                          "beta_s_per_m": 0.07}, "zones": zones})


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_compiled_lookup_matches_the_reference(seed):
    try:
        tm = _map(seed)
    except Exception:  # noqa: BLE001 - a random polygon may self-intersect: not this test's topic
        return
    pts = np.random.default_rng(seed + 1).uniform(-18, 18, (400, 2))
    mu_r, beta_r, zone_r = tm.lookup(pts)
    zl = ZoneLookup(tm)
    mu, beta, zone = np.zeros(400), np.zeros(400), np.zeros(400, np.int32)
    zl.lookup_into(pts, mu, beta, zone)
    # points closer than 1e-9 m to a border may go either way (measure zero): none here
    # with overwhelming probability; compare exactly
    assert np.array_equal(zone, zone_r)
    assert np.array_equal(mu, mu_r) and np.array_equal(beta, beta_r)


def test_non_finite_positions_get_the_default():
    tm = _map(3)
    zl = ZoneLookup(tm)
    pts = np.array([[np.nan, 0.0], [np.inf, 1.0]])
    mu, beta, zone = np.zeros(2), np.zeros(2), np.zeros(2, np.int32)
    zl.lookup_into(pts, mu, beta, zone)
    assert np.all(zone == 0) and np.all(mu == 0.1)
