"""The Sec. VII mission end to end: the paper's numbers, the error profile, convergence in dt.

Every test of the mission's numbers runs twice: on the timed reproduction
(experiments/paper_mission) and on its route version (experiments/paper_mission_path),
whose numbers must hold within the same bounds (issue 15)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rover_mj.metrics import V_BAR_EQ68, paper_metrics
from rover_mj.paths import experiments_dir
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation

pytestmark = pytest.mark.slow  # (every test here runs a whole mission)

SCENARIO = experiments_dir() / "paper_mission" / "scenario.toml"
ROUTE = experiments_dir() / "paper_mission_path" / "scenario.toml"


def run(dt_s: float = 0.001, scenario=SCENARIO):
    sc = load_scenario(scenario)
    sc = dataclasses.replace(sc, physics=dataclasses.replace(sc.physics, dt_s=dt_s))
    sim = Simulation(sc)
    # log every millisecond of simulated time whatever dt is (the windows are 1 ms exact)
    return sim, sim.run(log_every=max(1, int(round(0.001 / dt_s))))


@pytest.fixture(scope="module")
def timed():
    sim, res = run()
    return sim, res, {r.key: r for r in paper_metrics(res)}


@pytest.fixture(scope="module")
def route():
    sim, res = run(scenario=ROUTE)
    return sim, res, {r.key: r for r in paper_metrics(res)}


@pytest.fixture(scope="module", params=["timed", "route"])
def mission(request, timed, route):
    return timed if request.param == "timed" else route


def test_closed_form_quantities_within_2_percent(mission):
    _, _, m = mission
    # Eq. 68 for follower 1: 0.3764 m/s (the paper rounds to 0.375)
    assert m["v_bar_follower1"].ours == pytest.approx(V_BAR_EQ68, rel=0.02)
    # Eqs. 70-71 with v_nd = 0.75 m/s (follower 1's slot in the -0.1 rad/s turn at 1 m/s)
    lam = V_BAR_EQ68 / 0.75
    assert m["omega_adapted"].ours == pytest.approx(-0.1 * lam, rel=0.02)
    assert m["v_adapted_turn"].ours == pytest.approx(1.0 * lam, rel=0.02)
    # Eq. 69 on the straight: the command is follower 1's saturation speed
    assert m["v_cmd_straight_saturated"].ours == pytest.approx(V_BAR_EQ68, rel=0.02)


def test_events_happen_at_the_papers_times(mission):
    _, _, m = mission
    # within 1 s of the paper's narrative (the map is built for these times)
    assert m["t_saturation"].ours == pytest.approx(10.0, abs=1.0)
    assert m["t_unsaturation"].ours == pytest.approx(30.0, abs=1.0)
    assert m["t_switch"].ours == pytest.approx(80.0, abs=0.5)
    assert m["t_stop"].ours == pytest.approx(90.0, abs=0.5)


def test_formation_error_profile(mission):
    _, res, m = mission
    assert m["error_difficult"].ours < 1.0  # percent: < 1 % across the difficult patch
    assert m["error_convoy"].ours < 1.0  # ... and the convoy
    assert m["error_saturated"].ours < 8.0  # bounded while follower 1 is saturated ...
    assert m["error_saturated_growth"].ours <= 0.05  # ... and not growing (0.05 pp: noise)
    assert m["decay_after_switch"].ours < 10.0  # back under 1 % within 10 s of the switch
    assert m["rest_speed_end"].ours < 0.01  # every rover at rest at the end
    # the signal toggles once on and once off on the saturating patch (no chatter)
    sat = [e for e in res.events if e.rover == "follower1" and e.kind.startswith("saturation")
           and 8.0 < e.t_s < 40.0]
    assert [e.kind for e in sat] == ["saturation_reported", "saturation_cleared"]
    # estimates of follower 1 frozen while it is saturated
    frozen = ~res.estimating[:, 0]
    k = np.flatnonzero(frozen[1:] & frozen[:-1])
    assert k.size > 10000
    assert np.array_equal(res.theta[k + 1, 0], res.theta[k, 0])
    assert np.all(np.isfinite(res.xy_m)) and np.all(np.isfinite(res.theta))


def test_no_rover_touches_an_obstacle(mission):
    sim, res, _ = mission
    radii = np.array([r.radius_m for r in sim.sc.rovers])
    for zone in sim.terrain.obstacles():
        c = np.asarray(zone.center_m)
        gap = np.linalg.norm(res.xy_m - c, axis=2) - zone.radius_m - radii
        assert gap.min() > 0.2, zone.name  # 20 cm clearance at least
    assert not sim.plant.data.ncon  # no contact at the end either
    assert not res.events_of("collision")


def test_time_step_convergence(mission):
    sim, _, m1 = mission
    _, res2 = run(0.0005, sim.sc.source)
    m2 = {r.key: r for r in paper_metrics(res2)}
    # halving dt changes no number by more than 1 % of its value; for the ones near
    # zero an absolute tolerance: 0.05 percentage points of formation error, 1 mm/s
    absolute = {"error_saturated_growth": 0.05, "rest_speed_end": 0.001}
    for key, row in m1.items():
        a, b = row.ours, m2[key].ours
        tol = max(0.01 * abs(a), absolute.get(key, 0.0))
        assert abs(a - b) <= tol, (key, a, b)


@pytest.fixture(scope="module")
def ablations():
    from rover_mj.metrics import ABLATIONS

    out = {}
    for name, (overrides, _) in ABLATIONS.items():
        res = Simulation(load_scenario(SCENARIO, overrides)).run(log_every=10)
        out[name] = {r.key: r.ours for r in paper_metrics(res)}
    return out


def test_ablations_show_why_each_mechanism_is_there(timed, ablations):
    _, _, m = timed
    base = {k: r.ours for k, r in m.items()}
    # without speed adaptation the saturated follower falls behind without bound
    assert ablations["no_speed_adaptation"]["error_saturated"] > 10 * base["error_saturated"]
    assert ablations["no_speed_adaptation"]["error_saturated"] > 8.0
    # without the estimator freeze the estimates wind up: a larger error after unsaturation
    assert (ablations["no_estimator_freeze"]["error_after_unsaturation"]
            > 2 * base["error_after_unsaturation"])
    # a PD follower (estimates fixed at the easy-terrain values) tracks worse off easy ground
    assert ablations["pd_follower"]["error_difficult"] > 1.5 * base["error_difficult"]
    # tau = 0: the signal chatters on the patch (the paper's reason for the delay)
    assert base["signal_reports_patch"] == 1
    assert ablations["no_saturation_delay"]["signal_reports_patch"] > 1  # toggles on the patch


def test_headline_error_leaves_out_the_step_switch(mission):
    """`rover-mj run` prints the largest error outside step switches: the 80 s switch to a
    1.5 m line makes the slots jump (the error restarts at ~290 % of the new size by design),
    elsewhere the paper's bound while saturated (8 %) holds (measured 2.1 %)."""
    from rover_mj.metrics import summarize

    sim, res, _ = mission
    summary = summarize(res, sim.sc)
    assert summary["max_formation_error_after_rendezvous"] > 1.0
    assert summary["max_formation_error_outside_step_switches"] < 0.08
