"""Shared helpers for the tests: small scenarios and terrain maps built in code."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering; set before mujoco is imported

import numpy as np
import pytest

from rover_mj.plant import Plant
from rover_mj.scenario import scenario_from_dict
from rover_mj.terrain import terrain_from_dict, uniform_terrain

#: run first: its Python oracle needs no compiled loop for its first ~110 s (numba compiles
#: the oracle's kernels, then it steps 60000 times in Python)
ORACLE_FIRST = "tests/test_batch.py::test_batched_fleets_follow_their_lone_trajectories_exactly"
#: then tests that never run the mission loop (~50 s of CPU in 75 tests): the plant on a
#: grade, the rover models' conformance, the terrain maps. Fewer than the 97 tests xdist
#: hands the first worker at once, so the second worker's first tests need the loop and it
#: starts compiling at once.
LOOP_FREE = ("tests/test_slopes.py::test_pushed_at_f_max_", "tests/test_rover_models.py::",
             "tests/test_terrain.py::")


def _order(item) -> int:
    if item.nodeid == ORACLE_FIRST:
        return 0
    return 1 if item.nodeid.startswith(LOOP_FREE) else 2


def pytest_collection_modifyitems(items: list) -> None:
    """The longest Python-oracle test first, then tests that need no compiled loop.

    On a fresh numba cache the mission loop takes ~2-3 min to compile. The first process
    to need it compiles it under a lock (rover_mj.laws._jit.compile_once) and the others
    wait, then load it. Under ``-n 2`` xdist hands each worker a run of consecutive tests:
    in this order the first worker spends those minutes on work that needs no loop while
    the second compiles, instead of both compiling, or one waiting (README, Dependencies).
    The order changes nothing else: each test stands alone.
    """
    items.sort(key=_order)  # (stable: the rest in their order)


G = 3.7  # Mars gravity used throughout (m/s^2)


def one_rover(mass_kg: float = 30.0, f_max_n: float = 45.0, xy=(0.0, 0.0), **extra) -> dict:
    """A single-rover scenario dict."""
    return {"rovers": [{"name": "r0", "mass_kg": mass_kg, "f_max_n": f_max_n,
                        "start_xy_m": list(xy), **extra}]}


def make_plant(scenario: dict, terrain=None, mu: float = 0.1, beta: float = 0.07) -> Plant:
    """A plant for a scenario dict on a terrain map (uniform mu, beta by default)."""
    sc = scenario_from_dict(scenario)
    tm = terrain if terrain is not None else uniform_terrain(mu, beta)
    return Plant.from_scenario(sc, tm)


def patch_map(x_border: float, mu_in: float, beta_in: float, mu_out: float = 0.1,
              beta_out: float = 0.07) -> object:
    """Easy ground for x < x_border, a patch (mu_in, beta_in) for x >= x_border."""
    return terrain_from_dict({
        "default": {"name": "easy", "kind": "easy", "mu": mu_out, "beta_s_per_m": beta_out},
        "zones": [{"name": "patch", "kind": "saturating", "mu": mu_in, "beta_s_per_m": beta_in,
                   "shape": "rectangle", "center_m": [x_border + 500.0, 0.0],
                   "size_m": [1000.0, 1000.0]}],
    })


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
