"""K fleets in one MuJoCo world (rover_mj.batch): each fleet's trajectory equals its run alone.

Identity is exact (np.array_equal on every logged array, events equal): the fleets' kinematic
trees are independent in MuJoCo (block-diagonal mass matrix, constraints per island) and each
fleet's controller sees only its own rovers, so no tolerance is needed.
"""

from __future__ import annotations

import numpy as np
import pytest

from rover_mj.batch import BatchSimulation, batch_groups
from rover_mj.errors import InputError
from rover_mj.paths import experiments_dir
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation, terrain_of
from rover_mj.terrain import terrain_from_dict

PAPER = experiments_dir() / "paper_mission" / "scenario.toml"
WHEELED = experiments_dir() / "paper_mission_wheeled" / "scenario.toml"


def perturbed(tm, factor_mu: float, factor_beta: float):
    d = tm.to_dict()
    for z in [d["default"], *d["zones"]]:
        if "mu" in z:
            z["mu"] *= factor_mu
            z["beta_s_per_m"] *= factor_beta
    return terrain_from_dict(d)


def assert_same(a, b) -> None:
    for name, value in vars(a).items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, getattr(b, name)), name
    assert [(e.t_s, e.kind, e.rover, e.value) for e in a.events] == \
        [(e.t_s, e.kind, e.rover, e.value) for e in b.events]
    assert a.aborted == b.aborted


def test_batched_fleets_follow_their_lone_trajectories_exactly():
    sc0 = load_scenario(PAPER)
    tm0 = terrain_of(sc0)
    sc2 = load_scenario(PAPER, {"rovers[1]": {"start_xy_m": [1.3, -1.1], "k_s2": 30.0},
                                "seed": 5, "comms": {"followers_to_leader": {
                                    "delay_s": 0.1, "drop_probability": 0.1}}})
    # a fleet of another size on the same map: the leader and one follower
    import dataclasses

    sc3 = dataclasses.replace(sc0, rovers=sc0.rovers[:2], name="two rovers")
    jobs = [(sc0, tm0), (sc0, perturbed(tm0, 1.2, 0.9)), (sc2, tm0), (sc3, tm0)]
    # 15 s: rendezvous, the first turn, follower 1 saturating (from ~9.5 s), the leader adapting
    alone = [Simulation(sc, tm).run(15.0, log_every=10) for sc, tm in jobs]
    batch = BatchSimulation(jobs).run(15.0, log_every=10)
    assert alone[0].saturated[:, 1].any() and not np.array_equal(alone[0].xy_m, alone[1].xy_m)
    for a, b in zip(alone, batch, strict=True):
        assert_same(a, b)


def test_batched_wheeled_fleets_with_contacts_are_exact_too():
    """Three wheeled fleets: 72 dofs together, 24 alone. MuJoCo's jacobian "auto" would make
    the shared world sparse (>= 60 dofs) and each fleet alone dense (different rounding:
    ~1e-15 m after 0.3 s); the batch forces the mode each fleet has alone."""
    sc0 = load_scenario(WHEELED)
    sc1 = load_scenario(WHEELED, {"rovers[2]": {"start_xy_m": [3.5, -1.9]}})
    sc2 = load_scenario(WHEELED, {"rovers[1]": {"start_xy_m": [1.1, -1.3]}})
    jobs = [(sc0, None), (sc1, None), (sc2, None)]
    alone = [Simulation(sc).run(5.0, log_every=10) for sc, _ in jobs]
    batch = BatchSimulation(jobs).run(5.0, log_every=10)
    for a, b in zip(alone, batch, strict=True):
        assert_same(a, b)


def test_until_the_mission_ends_each_fleet_stops_on_its_own():
    """Fleets whose missions end at different times: each result is as long as alone."""
    base = {"rovers": [{"name": "l"}, {"name": "f", "start_xy_m": [2.0, -2.0]}],
            "uniform_mu": 0.1, "uniform_beta_s_per_m": 0.07}
    from rover_mj.scenario import scenario_from_dict

    short = scenario_from_dict(base | {"phases": [{"kind": "straight", "duration_s": 2.0}]})
    long = scenario_from_dict(base | {"phases": [{"kind": "straight", "duration_s": 3.5}]})
    alone = [Simulation(sc).run() for sc in (short, long)]
    batch = BatchSimulation([(short, None), (long, None)]).run()
    assert alone[0].t_s.size < alone[1].t_s.size
    for a, b in zip(alone, batch, strict=True):
        assert_same(a, b)


def test_groups_and_refusal_of_a_different_geometry():
    sc = load_scenario(PAPER)
    tm = terrain_of(sc)
    other = terrain_from_dict({"default": {"name": "e", "kind": "easy", "mu": 0.1,
                                           "beta_s_per_m": 0.07}})
    jobs = [(sc, tm), (sc, other), (sc, perturbed(tm, 1.1, 1.1)), (sc, tm)]
    assert batch_groups(jobs) == [[0, 2, 3], [1]]  # friction may differ, geometry not
    assert batch_groups(jobs, max_fleets=2) == [[0, 2], [1], [3]]
    with pytest.raises(InputError, match="geometry"):
        BatchSimulation(jobs[:2])
