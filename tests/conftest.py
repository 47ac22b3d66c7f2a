"""Shared helpers for the tests: small scenarios and terrain maps built in code."""

from __future__ import annotations

import os
import subprocess
import sys

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering; set before mujoco is imported

import numpy as np
import pytest

from rover_mj.plant import Plant
from rover_mj.scenario import scenario_from_dict
from rover_mj.terrain import terrain_from_dict, uniform_terrain


def pytest_configure(config: pytest.Config) -> None:
    """Under xdist (``-n 2``), compile the mission loop once before the workers start.

    In a fresh environment each worker would compile the loop itself, in parallel, ~130 s
    each on a 2-core machine, and so would the CLI tests' child processes that run before a
    worker's compile is on disk: the suite's largest single cost. One compile here
    (``rover_mj.sweep.runner.warm_up``, in a child process, into numba's disk cache) and
    every worker loads it (README, Dependencies). With the cache already warm: ~3 s.
    """
    if os.environ.get("PYTEST_XDIST_WORKER") or config.getoption("dist", "no") == "no":
        return
    try:  # (a failed or slow warm-up leaves the workers to compile: slower, not wrong)
        subprocess.run([sys.executable, "-c",
                        "from rover_mj.sweep.runner import warm_up; warm_up()"],
                       check=False, timeout=900, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        pass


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
