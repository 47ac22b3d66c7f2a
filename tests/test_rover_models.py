"""Conformance of every rover model in models/rovers/ with the rover seam.

Each MJCF file there must have an adapter in rover_mj.rovers.REGISTRY, compile alone
and attached several times, and behave as the formation layer expects of a rover:
planar state consistent with MuJoCo's own motion, a constant planar force moves it that
way, saturation is reported, it stops and stays at rest on terrain, deterministic.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import make_plant

from rover_mj.paths import models_dir
from rover_mj.rovers import REGISTRY
from rover_mj.scenario import scenario_from_dict

MODEL_FILES = sorted((models_dir() / "rovers").glob("*.xml"))
BY_FILE = {m.mjcf_file: m for m in REGISTRY.values() if m.mjcf_file}
#: a user's own MJCF in the style of MuJoCo's car.xml (tendon motors), through the adapter
#: "external_diff_drive": held to the same conformance as rover_mj's own models
TENDON_CAR = Path(__file__).parent / "fixtures" / "tendon_car.xml"
CASES = [(p, BY_FILE.get(p.name), {}) for p in MODEL_FILES] + [
    (TENDON_CAR, REGISTRY["external_diff_drive"], {"external": {"file": str(TENDON_CAR)}})]
IDS = [p.stem for p in MODEL_FILES] + ["tendon_car(external)"]
DT = 0.001


def fleet(model_name: str, n: int = 3, heading_deg: float = 0.0, **extra) -> dict:
    return {"rovers": [{"name": f"r{i}", "model": model_name, "mass_kg": 30.0, "f_max_n": 45.0,
                        "start_xy_m": [4.0 * i, 0.0], "start_heading_deg": heading_deg, **extra}
                       for i in range(n)]}


def test_every_model_file_has_an_adapter():
    assert MODEL_FILES
    for path in MODEL_FILES:
        assert path.name in BY_FILE, f"{path.name} has no adapter in rover_mj.rovers.REGISTRY"


@pytest.mark.no_loop
@pytest.mark.parametrize("path,adapter,extra", CASES, ids=IDS)
def test_compiles_alone_and_attached(path, adapter, extra):
    model = mujoco.MjModel.from_xml_path(str(path))  # alone
    assert model.nu >= 1
    p = make_plant(fleet(adapter.name, 3, **extra))
    names_needed = adapter.names(scenario_from_dict(fleet(adapter.name, 1, **extra)).rovers[0])
    assert names_needed
    for i in range(3):  # every name the adapter needs resolves with the prefix
        for kind, names in names_needed.items():
            for name in names:
                assert getattr(p.model, kind)(f"r{i}/{name}").id >= 0


@pytest.mark.no_loop
@pytest.mark.parametrize("path,adapter,extra", CASES, ids=IDS)
def test_state_force_saturation_rest_determinism(path, adapter, extra):
    def run():
        # heading along the push: a wheeled rover pushed sideways first turns (terrain acts
        # along its heading), which is its physics, not a fault of the seam
        p = make_plant(fleet(adapter.name, 2, heading_deg=30.0, **extra), mu=0.1, beta=0.07)
        x0 = p.observe().xy_m.copy()
        # rover 0 pushed along 30 deg below F_max, rover 1 far above it
        a = math.radians(30.0)
        u = np.array([math.cos(a), math.sin(a)])
        f = np.array([30.0 * u, 500.0 * u])
        xy_prev = x0.copy()
        for k in range(2000):
            sat = p.step(f)
            obs = p.observe()
            if k > 10:  # planar velocity consistent with the motion MuJoCo integrates
                v_fd = (obs.xy_m - xy_prev) / DT
                assert np.allclose(v_fd, obs.v_m_s, atol=1e-3 + 1e-3 * np.abs(obs.v_m_s).max())
            xy_prev = obs.xy_m.copy()
        assert not sat[0] and sat[1]  # saturation reported only above F_max
        d = p.observe().xy_m - x0
        assert np.allclose(d / np.linalg.norm(d, axis=1)[:, None], u, atol=1e-3)
        heading = p.observe().heading_rad
        assert np.allclose(np.cos(heading - a), 1.0, atol=1e-6)
        # released: it stops and stays at rest
        zero = np.zeros((2, 2))
        for _ in range(6000):
            p.step(zero)
        x_rest = p.observe().xy_m.copy()
        for _ in range(2000):
            p.step(zero)
        assert np.linalg.norm(p.observe().xy_m - x_rest, axis=1).max() < 1e-6
        assert p.observe().speed_m_s.max() < 1e-6
        return p.data.qpos.copy()

    assert np.array_equal(run(), run())
