"""The paper mission with all three rovers wheeled (experiments/paper_mission_wheeled).

The same timeline, gains and map-building rules as the point-mass mission; the rovers are
the diff_drive model under the same formation controllers. What must hold: the same
events in the same order, bounded formation error, no tipping, no obstacle touched.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover_mj.metrics import V_BAR_EQ68, paper_metrics
from rover_mj.paths import experiments_dir
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation

pytestmark = pytest.mark.slow  # (every test here runs a whole mission)

SCENARIO = experiments_dir() / "paper_mission_wheeled" / "scenario.toml"


class Tilt:
    def __init__(self) -> None:
        self.max_rad = 0.0

    def __call__(self, sim) -> None:
        self.max_rad = max(self.max_rad, float(sim.plant.tilt_rad().max()))


@pytest.fixture(scope="module")
def mission():
    sc = load_scenario(SCENARIO)
    assert {r.model for r in sc.rovers} == {"diff_drive"}
    tilt = Tilt()
    res = Simulation(sc).run(log_every=10, monitors=((tilt, 20),))
    return sc, res, {r.key: r for r in paper_metrics(res)}, tilt


def test_same_events_as_the_point_mass_mission(mission):
    sc, res, m, _ = mission
    assert not res.aborted
    kinds = [e.kind for e in res.events]
    assert "rendezvous_done" in kinds
    starts = [int(e.value) for e in res.events if e.kind == "phase_start"]
    assert starts == list(range(len(sc.phases)))  # every phase, in order: ladder, convoy, switch, stop
    on = [e.t_s for e in res.events_of("saturation_reported") if e.rover == "follower1"]
    off = [e.t_s for e in res.events_of("saturation_cleared") if e.rover == "follower1"]
    assert on and off and on[0] == pytest.approx(10.0, abs=1.0) and off[-1] == pytest.approx(30.0, abs=2.5)
    assert not res.events_of("impassable") and not res.events_of("rendezvous_stalled")
    # speed adaptation: follower 1 saturates at Eq. 68's speed and the leader slows to it
    # (2 %: the wheeled rover's effective mass and torque box; measured -0.1 %)
    assert m["v_bar_follower1"].ours == pytest.approx(V_BAR_EQ68, rel=0.02)
    assert m["v_cmd_straight_saturated"].ours == pytest.approx(V_BAR_EQ68, rel=0.02)
    # at rest after the stop
    assert res.speed_m_s()[-1].max() < 0.01


def test_bounded_error_no_tipping_no_contact(mission):
    _, res, m, tilt = mission
    # from the end of the rendezvous to the 80 s step switch (which restarts the error by
    # design) the paper's bound while saturated (8 %, PAPER-NOTES) holds throughout
    # (measured 2.1 %, the point mass 2.1 % too)
    window = (res.phase >= 1) & (res.phase < 9)
    assert res.formation_error[window].max() < 0.08
    # after the switch the error decays to < 1 % in about the paper's 8 s (point mass 7.2 s)
    assert m["decay_after_switch"].ours < 10.0  # s (measured 7.3)
    assert m["error_difficult"].ours < 1.0  # % (measured 0.52)
    assert not res.events_of("collision")
    assert math.degrees(tilt.max_rad) < 2.0  # measured 0.07 deg
    assert np.all(np.isfinite(res.xy_m))


def _experiment():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "pmw_run", experiments_dir() / "paper_mission_wheeled" / "run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_wheeled_table_bounds_hold(mission):
    """The bounds the experiment's table states for the wheeled fleet, with their reasons
    (run.wheeled_bounds: the table and this test use the same rows)."""
    _, res, m, _ = mission
    bounds = _experiment().wheeled_bounds(res, list(m.values()))
    assert {k for k, *_ in bounds} == {"omega_adapted", "error_convoy", "signal_reports_patch"}
    for key, value, bound, holds, _ in bounds:
        assert holds, (key, value, bound)
    # the point-mass rule the wheeled fleet no longer meets exactly: Eq. 70 with Eq. 68's
    # v_bar would give -0.0502 rad/s; the wheeled turn rate is 3-4 % slower, for its reason
    assert 0.02 < abs(m["omega_adapted"].ours / -0.0502 - 1) < 0.06


def test_ultimate_bound_within_the_notes_estimate():
    """Uniform easy ground, the first turn's motion (1 m/s, -0.1 rad/s) for 40 s: the error
    settles to an ultimate bound (Theorem 1 no longer gives 0 for a wheeled rover). It must
    stay below WHEELED-NOTES' estimate for d = 0.3 m, ~1.3 mm (measured 0.09 mm / 0.51 mm;
    the point mass 0.04 / 0.19 mm). Before the leader took omega_0 from its yaw rate it was
    6.4 / 29 mm: this test catches that regression."""
    err = _experiment().steady_turn_error_mm("diff_drive", 40.0)
    assert max(err.values()) < 1.3, err
