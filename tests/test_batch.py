"""K fleets in one MuJoCo world (rover_mj.batch): each fleet's trajectory equals its run alone.

Every run goes through the one mission loop (rover_mj.fleet_loop: controllers as arrays over
all fleets, MuJoCo stepped inside compiled code; a lone rover_mj.sim.Simulation is a batch of
one). The reference "alone" here is tests/oracle_sim.py: the former per-step Python loop of one
fleet (Python channels, Mission, CommandShaper, SpeedRegulator, plant.step), kept as an
independent statement of the rules. Batches and lone runs must equal it bit for bit.

Identity is exact (np.array_equal on every logged array, events equal): the fleets' kinematic
trees are independent in MuJoCo (block-diagonal mass matrix, constraints per island) and each
fleet's controller sees only its own rovers, so no tolerance is needed.
"""

from __future__ import annotations

import numpy as np
import pytest
from oracle_sim import OracleSimulation as Simulation

from rover_mj.batch import BatchSimulation, batch_groups
from rover_mj.errors import InputError
from rover_mj.paths import experiments_dir
from rover_mj.scenario import load_scenario, scenario_from_dict
from rover_mj.sim import terrain_of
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
    assert [(e.t_s, e.kind, e.rover, e.value, e.text) for e in a.events] == \
        [(e.t_s, e.kind, e.rover, e.value, e.text) for e in b.events]
    assert a.aborted == b.aborted
    assert (a.names, a.zone_names, a.phase_kinds) == (b.names, b.zone_names, b.phase_kinds)


@pytest.mark.slow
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


@pytest.mark.slow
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


FEATURE_MAP = {"default": {"name": "easy", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
           "zones": [{"name": "rock", "kind": "obstacle", "shape": "circle",
                      "center_m": [5.0, -3.0], "radius_m": 1.0},
                     {"name": "mud", "kind": "impassable", "mu": 0.6, "beta_s_per_m": 0.3,
                      "shape": "rectangle", "center_m": [-20.0, 2.5], "size_m": [6.0, 6.0],
                      "angle_deg": 0.0}]}


def _rover(name, xy, **kw):
    return {"name": name, "start_xy_m": list(xy), "start_heading_deg": 90.0, **kw}


LINE = {"shape": "line", "spacing_m": 2.5}


def feature_scenarios():
    """Five fleets that between them take every branch of the loop."""
    # a: follower2 blocked by the rock during the rendezvous: stall, contact, timeout (abort)
    a = {"rovers": [_rover("l", (0, 0)), _rover("f1", (-3, -4)), _rover("f2", (5, -6))],
         "formation": LINE, "coordination": {"stall_s": 3.0},
         "phases": [{"kind": "rendezvous", "timeout_s": 8.0},
                    {"kind": "straight", "duration_s": 3.0, "speed_m_s": 1.0}]}
    # b: every phase kind; lossy, delayed links both ways, f2 with links of its own
    b = {"rovers": [_rover("l", (10, 0)), _rover("f1", (12.3, -0.2)), _rover("f2", (14.9, 0.1),
                    estimate=False, downlink={"delay_s": 0.05, "drop_probability": 0.4},
                    uplink={"delay_s": 0.2, "drop_probability": 0.1})],
         "formation": LINE, "seed": 3,
         "comms": {"leader_to_followers": {"delay_s": 0.02, "drop_probability": 0.2},
                   "followers_to_leader": {"delay_s": 0.1, "drop_probability": 0.3}},
         "phases": [{"kind": "rendezvous", "timeout_s": 10.0},
                    {"kind": "turn", "speed_m_s": 0.8, "turn_rate_rad_s": 0.2,
                     "until_heading_deg": 120.0},
                    {"kind": "switch", "transition": "ladder", "duration_s": 2.0,
                     "formation": {"shape": "column", "spacing_m": 2.5}},
                    {"kind": "switch", "transition": "step", "duration_s": 1.0,
                     "formation": {"shape": "wedge", "spacing_m": 2.5, "wedge_half_angle_deg": 45}},
                    {"kind": "convoy", "duration_s": 3.0, "turn_rate_rad_s": -0.3,
                     "formation": {"shape": "convoy", "spacing_m": 2.5}},
                    {"kind": "straight", "duration_s": 1.0},
                    {"kind": "stop", "duration_s": 0.5}]}
    # c: a leader alone
    c = {"rovers": [_rover("solo", (-10, 0))],
         "phases": [{"kind": "straight", "duration_s": 4.0, "speed_m_s": 0.5}]}
    # d: follower1 starts in mud it cannot leave: its report makes the fleet stop
    d = {"rovers": [_rover("l", (-22.5, 0)), _rover("f1", (-20, 1), f_max_n=20.0)],
         "formation": {"shape": "line", "spacing_m": 2.5},
         "coordination": {"freeze_estimates": False},
         "phases": [{"kind": "straight", "duration_s": 20.0, "speed_m_s": 0.5}]}
    # e: b without speed adaptation, its [comms] ideal (f2 keeps its own links)
    e = dict(b, comms={}, coordination={"speed_adaptation": False}, seed=1)
    return [scenario_from_dict(x) for x in (a, b, c, d, e)], terrain_from_dict(FEATURE_MAP)


@pytest.mark.slow
def test_every_branch_of_the_loop_is_exact_in_a_batch():
    """Rendezvous done and timed out (stall, contact, abort), a turn ended on its heading,
    ladder and step switches, a convoy, a final stop, lossy delayed links both ways, a
    follower that does not estimate, unfrozen estimates, impassable terrain, a leader alone,
    adaptation off; fleets ending at different times. Every logged array and event equal."""
    scs, tm = feature_scenarios()
    alone = [Simulation(sc, terrain=tm).run(log_every=10) for sc in scs]
    kinds = [{e.kind for e in r.events} for r in alone]
    # the features happen (else the identity below would prove less than it says)
    assert {"collision", "rendezvous_stalled", "mission_aborted"} <= kinds[0]
    assert {"rendezvous_done", "mission_end"} <= kinds[1] and "impassable" in kinds[3]
    assert set(alone[1].phase_kinds.values()) >= {"turn", "switch", "convoy", "stop"}
    assert np.any(alone[1].phase == 4) and alone[1].phase[-1] == 6, "convoy, then the stop"
    assert len({r.t_s.size for r in alone}) == len(alone), "each ends at its own time"
    batch = BatchSimulation([(sc, tm) for sc in scs]).run(log_every=10)
    for a, b in zip(alone, batch, strict=True):
        assert_same(a, b)


@pytest.mark.slow
def test_fleets_cut_on_the_step_of_a_flag_or_phase_change_are_exact():
    """A fleet whose run ends on the very step of an in-formation flag (the step's events
    belong to it) or of a phase start (its mission must not advance after it has stopped,
    though other fleets' phases go on changing)."""
    import dataclasses

    scs, tm = feature_scenarios()
    full = scs[1]
    ref = Simulation(full, terrain=tm).run()
    dt = full.physics.dt_s
    flag = next(e for e in ref.events if e.kind == "in_formation")
    ladder = [e for e in ref.events if e.kind == "phase_start"][2]  # the ladder switch
    cut = [dataclasses.replace(full, duration_s=(int(np.searchsorted(ref.t_s, e.t_s)) + 1) * dt)
           for e in (flag, ladder)]
    jobs = [(sc, tm) for sc in (*cut, full)]
    alone = [Simulation(sc, terrain=tm).run() for sc, _ in jobs]
    assert alone[0].events[-1].kind == "in_formation" and alone[0].t_s[-1] == flag.t_s
    assert alone[1].events[-1].kind == "phase_start" and alone[1].t_s[-1] == ladder.t_s
    batch = BatchSimulation(jobs).run()
    for a, b in zip(alone, batch, strict=True):
        assert_same(a, b)


@pytest.mark.slow
def test_draw_refills_and_path_growth_are_exact():
    """The rare paths of the fleet loop forced often: lossy channels' random draws refilled
    every few steps (both links of fleet b; a block of 8 draws), and the convoy path buffer
    doubled from 32 samples (b's convoy records ~900)."""
    scs, tm = feature_scenarios()
    jobs = [(scs[1], tm), (scs[2], tm), (scs[4], tm)]
    alone = [Simulation(sc, terrain=tm).run(log_every=10) for sc, _ in jobs]
    batch = BatchSimulation(jobs, rand_block=8, path_capacity=32)
    results = batch.run(log_every=10)
    assert batch.loop.refills > 1000, "refilled all along (13 s: ~1600 down-link blocks)"
    assert batch.loop.path_s.shape[1] >= 512, "the path buffer grew"
    for a, b in zip(alone, results, strict=True):
        assert_same(a, b)


WEDGE = experiments_dir() / "wedge_random" / "scenario.toml"


def test_fleets_share_a_world_only_within_their_sharing_class():
    """Point-mass fleets share; fleets of wheeled rovers (8 dofs each) share among
    themselves; a point-mass leader with wheeled followers runs alone. Each allowed grouping
    is exact."""
    from rover_mj.batch import sharing_class

    wheels = {f"rovers[{i}]": {"model": "diff_drive"} for i in range(5)}
    pm, wh = load_scenario(WEDGE), load_scenario(WEDGE, wheels)
    mx = load_scenario(WEDGE, {k: v for k, v in wheels.items() if k != "rovers[0]"})
    assert [sharing_class(sc) for sc in (pm, wh, mx)] == ["point_mass", "blocks", ""]
    jobs = [(pm, None), (wh, None), (mx, None), (pm, None), (wh, None), (mx, None)]
    assert batch_groups(jobs) == [[0, 3], [1, 4], [2], [5]]
    # wheeled fleets share only with fleets of their size (a lone wheeled leader beside a
    # larger wheeled fleet drifted: docs/sweeps.md); point-mass fleets of any size share
    import dataclasses

    wh1, pm1 = (dataclasses.replace(sc, rovers=sc.rovers[:1]) for sc in (wh, pm))
    assert batch_groups([(wh, None), (wh1, None), (wh, None), (wh1, None)]) == [[0, 2], [1, 3]]
    # (and of their kind of mission: a phase that ends on the route makes it a route mission)
    route = dataclasses.replace(wh, phases=(dataclasses.replace(wh.phases[0], distance_m=5.0),
                                            *wh.phases[1:]))
    assert batch_groups([(wh, None), (route, None)]) == [[0], [1]]
    assert batch_groups([(pm, None), (pm1, None)]) == [[0, 1]]
    with pytest.raises(InputError, match=r"sharing classes .* are \[''\]"):
        BatchSimulation([(mx, None), (mx, None)])
    with pytest.raises(InputError, match=r"sharing classes .* are \['blocks', 'point_mass'\]"):
        BatchSimulation([(pm, None), (wh, None)])
    wh2 = load_scenario(WEDGE, wheels | {"rovers[3]": {"model": "diff_drive",
                                                       "start_xy_m": [-4.0, -3.5]}})
    for group in ([(wh, None), (wh2, None)], [(mx, None)]):
        alone = [Simulation(sc).run(1.0, log_every=10) for sc, _ in group]
        for a, b in zip(alone, BatchSimulation(group).run(1.0, log_every=10), strict=True):
            assert_same(a, b)


def test_why_mixed_fleets_run_alone(monkeypatch):
    """The rule's reason, measured: with the refusal bypassed, two mixed fleets in one world
    drift from their lone runs (~1e-16 m/s within a few steps; MuJoCo 4.0.1). Skipped, not
    failed, if a MuJoCo version stops drifting: the rule could then be relaxed."""
    import rover_mj.batch as batch

    wheels = {f"rovers[{i}]": {"model": "diff_drive"} for i in range(1, 5)}
    mx = load_scenario(WEDGE, wheels)
    monkeypatch.setattr(batch, "sharing_class", lambda sc: "bypassed")
    alone = Simulation(mx).run(0.05)
    shared = batch.BatchSimulation([(mx, None), (mx, None)]).run(0.05)
    same = [np.array_equal(alone.v_m_s, r.v_m_s) for r in shared]
    if all(same):
        pytest.skip("this MuJoCo keeps mixed fleets exact in a shared world")
    assert not all(same)
    assert max(np.abs(alone.v_m_s - r.v_m_s).max() for r in shared) < 1e-12, "rounding only"
