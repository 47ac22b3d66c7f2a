"""Timed faults (docs/faults.md): a degraded actuator's saturated speed is Eq. 68 with the
degraded F_max, and the leader's commands follow Eqs. 69-71 from its report."""

from __future__ import annotations

import numpy as np
import pytest

from rover_mj.errors import InputError
from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation

G, MU, BETA = 3.7, 0.1, 0.07  # Mars, the uniform default terrain


def eq68(f_max_n: float, mass_kg: float) -> float:
    """v_bar = (F_max - mu m g) / (beta m g)   (Eq. 68)."""
    return (f_max_n - MU * mass_kg * G) / (BETA * mass_kg * G)


def fleet(faults: list[dict], phases: list[dict] | None = None) -> dict:
    return {"rovers": [{"name": "leader", "start_heading_deg": 0.0, "f_max_n": 90.0,
                        "mass_kg": 45.0},
                       {"name": "f1", "start_xy_m": [0.0, -2.5], "start_heading_deg": 0.0}],
            "phases": phases or [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 40.0},
                                 {"kind": "turn", "turn_rate_rad_s": -0.05, "duration_s": 30.0}],
            "faults": faults}


@pytest.fixture(scope="module")
def degraded():
    d = fleet([{"t_s": 5.0, "rover": "f1", "kind": "f_max", "fraction": 0.3}])
    return Simulation(scenario_from_dict(d)).run()


def test_a_degraded_actuator_saturates_at_eq68(degraded):
    """F_max of follower 1 (30 kg) falls to 30 % of 45 N at 5 s: Eq. 68 gives 0.3089 m/s,
    below the 1 m/s it needs, so it saturates and settles there (within 1.5 %), on the
    straight and in the turn."""
    r = degraded
    fault = r.events_of("fault")
    assert len(fault) == 1 and fault[0].t_s == pytest.approx(5.0) and "13.5 N" in fault[0].text
    v_bar = eq68(0.3 * 45.0, 30.0)
    speed = np.hypot(r.v_m_s[:, 1, 0], r.v_m_s[:, 1, 1])
    for a, b in ((20.0, 40.0), (55.0, 70.0)):
        w = (r.t_s > a) & (r.t_s < b)
        assert r.saturated[w, 1].all()
        assert np.median(speed[w]) == pytest.approx(v_bar, rel=0.015)
    before = r.t_s < 5.0
    assert not r.saturated[before & (r.t_s > 3.0), 1].any()  # healthy before the fault


def test_the_leader_follows_eqs_69_to_71_from_the_report(degraded):
    """lambda = v_bar / |v_nd| (Eq. 71): on the straight the follower's slot moves at v_0d =
    1 m/s, so v_bar_0d = v_bar (Eq. 69); in the -0.05 rad/s turn its slot (2.5 m inside)
    moves at 1 - 0.05 x 2.5 = 0.875 m/s, so v_bar_0d = v_bar / 0.875 and omega_bar_0d =
    -0.05 v_bar / 0.875 (Eq. 70). Within 2 %."""
    r = degraded
    v_bar = eq68(0.3 * 45.0, 30.0)
    w1 = (r.t_s > 20.0) & (r.t_s < 40.0)
    w2 = (r.t_s > 55.0) & (r.t_s < 70.0)
    assert np.median(r.v_cmd_m_s[w1]) == pytest.approx(v_bar, rel=0.02)
    lam = v_bar / 0.875
    assert np.median(r.v_cmd_m_s[w2]) == pytest.approx(lam, rel=0.02)
    assert np.median(r.omega_cmd_rad_s[w2]) == pytest.approx(-0.05 * lam, rel=0.02)


def test_a_degraded_leader_saturates_at_eq68_too():
    """The leader's F_max falls to 25 % of 90 N: Eq. 68 gives (22.5 - 16.65) / 11.655 =
    0.502 m/s for its 45 kg; its PI saturates (Eq. 30) and it settles there (1.5 %)."""
    d = fleet([{"t_s": 4.0, "rover": "leader", "fraction": 0.25}],
              phases=[{"kind": "straight", "speed_m_s": 1.0, "duration_s": 40.0}])
    r = Simulation(scenario_from_dict(d)).run()
    w = r.t_s > 25.0
    speed = np.hypot(r.v_m_s[w, 0, 0], r.v_m_s[w, 0, 1])
    assert np.median(speed) == pytest.approx(eq68(0.25 * 90.0, 45.0), rel=0.015)


@pytest.mark.parametrize(("fault", "key", "words"), [
    ({"t_s": 500.0, "rover": "f1", "fraction": 0.5}, "faults[0].t_s", "not within the run"),
    ({"t_s": -1.0, "rover": "f1", "fraction": 0.5}, "faults[0].t_s", "not within the run"),
    ({"t_s": 1.0, "rover": "f9", "fraction": 0.5}, "faults[0].rover", "no rover named 'f9'"),
    ({"t_s": 1.0, "rover": "f1", "fraction": 0.0}, "faults[0].fraction", "(0, 1]"),
    ({"t_s": 1.0, "rover": "f1", "fraction": 1.5}, "faults[0].fraction", "(0, 1]"),
    ({"t_s": 1.0, "rover": "f1", "kind": "explode"}, "faults[0].kind", "explode"),
])
def test_bad_faults_are_refused(fault, key, words):
    with pytest.raises(InputError) as info:
        scenario_from_dict(fleet([fault]), source="s.toml")
    assert info.value.key == key and words in str(info.value), str(info.value)
