"""Shared helpers for the tests: small scenarios and terrain maps built in code."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering; set before mujoco is imported

import numpy as np
import pytest

from rover_mj.plant import Plant
from rover_mj.scenario import scenario_from_dict
from rover_mj.terrain import terrain_from_dict, uniform_terrain

#: the longest Python-oracle test: its oracle (~45 s cold: numba compiles the oracle's
#: kernels, then 60000 Python steps) needs no compiled loop; its batch at the end does
ORACLE_FIRST = "tests/test_batch.py::test_batched_fleets_follow_their_lone_trajectories_exactly"


def _order(item) -> int:
    if item.get_closest_marker("no_loop") is not None:
        return 0
    return 1 if item.nodeid == ORACLE_FIRST else 2


def pytest_collection_modifyitems(items: list) -> None:
    """Tests marked ``no_loop`` first, then the longest Python-oracle test, then the rest.

    On a fresh numba cache the mission loop takes ~2-3 min to compile. The first process
    to need it compiles it under a lock (rover_mj.laws._jit.compile_once) and the others
    wait, then load it. Under ``-n 2`` xdist hands each worker a run of consecutive tests
    (a quarter of its share: 97 of 776). In this order the first worker spends those
    minutes on ~95 tests that need no loop (~60 s) and the oracle's Python part (~45 s),
    while the second worker's first test needs the loop and compiles it at once, instead of
    both compiling, or one waiting (README, Dependencies). The order changes nothing else:
    each test stands alone. A ``no_loop`` test that runs the loop fails (below).
    """
    items.sort(key=_order)  # (stable: the rest in their order)
    COLLECTED[:] = [sum(_order(it) == 0 for it in items), len(items)]


#: (tests marked no_loop, tests collected) in this session (tests/test_architecture.py)
COLLECTED = [0, 0]


@pytest.fixture(autouse=True)
def _no_loop_means_no_loop(request, monkeypatch):
    """A test marked ``no_loop`` (it runs first, while the loop compiles) fails if it runs
    the mission loop: a mark that has gone stale would make a worker wait for the compile."""
    if request.node.get_closest_marker("no_loop") is None:
        return
    import rover_mj.fleet_loop

    def refuse(*_args):
        raise AssertionError("marked no_loop, but it runs the mission loop: remove the mark")

    monkeypatch.setattr(rover_mj.fleet_loop, "compile_once", refuse)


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
