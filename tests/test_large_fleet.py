"""A fleet of 500 rovers: a leader and 499 followers in one column (the other size edge, a
leader alone, is in tests/test_edges.py).

Each follower's law sees only the leader's message and its own state, so a follower's
motion cannot depend on how many others follow the same leader. The 499 followers start
with the same offset from their slots, so in their slots' frame they all run the same
error dynamics. And on uniform terrain with unsaturated rovers, Theorem 1 holds for each:
V_n never increases (Eq. 59).
"""

from __future__ import annotations

import numpy as np
import pytest

from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation

pytestmark = pytest.mark.slow  # (a 500-rover fleet, built and run twice: ~6 s)

#: every follower starts this far from its slot (m): e_n(0) = (-0.3, 0.2)
OFFSET_M = (0.3, -0.2)


def column(n: int) -> dict:
    """A leader and ``n - 1`` followers 1 m apart, F_max high enough that nobody saturates."""
    rovers = [{"name": "leader", "mass_kg": 45.0, "f_max_n": 900.0, "start_xy_m": [0.0, 0.0]}]
    rovers += [{"name": f"f{i}", "mass_kg": 30.0, "f_max_n": 450.0, "k_s2": 36.0,
                "c_s1": 24.0, "p_s1": 2.25,
                "start_xy_m": [OFFSET_M[0], -1.0 * i + OFFSET_M[1]]} for i in range(1, n)]
    return {"name": f"column{n}", "rovers": rovers,
            "formation": {"shape": "column", "spacing_m": 1.0},
            "phases": [{"kind": "straight", "duration_s": 100.0, "speed_m_s": 1.0}]}


@pytest.fixture(scope="module")
def runs():
    out = {}
    for n in (4, 500):
        sim = Simulation(scenario_from_dict(column(n)))
        out[n] = (sim.run(2.0), sim.loop.python_steps)
    return out


def test_a_fleet_of_500_runs_compiled_and_unsaturated(runs):
    res, python_steps = runs[500]
    assert python_steps == 0  # every step in the compiled loop
    assert res.xy_m.shape == (2000, 500, 2) and np.isfinite(res.xy_m).all()
    assert not res.saturated.any()  # (the premise of the two tests below)


def test_a_follower_moves_the_same_however_many_follow_its_leader(runs):
    small, big = runs[4][0], runs[500][0]
    # the leader and the first three followers, bit for bit: nothing couples the followers
    assert np.array_equal(small.xy_m, big.xy_m[:, :4])
    assert np.array_equal(small.v_m_s, big.v_m_s[:, :4])
    assert np.array_equal(small.theta, big.theta[:, :3])
    # every follower runs the first one's error dynamics in its slot's frame. They differ
    # by rounding only: positions up to 500 m carry ulps of 1.1e-13 m, and the error of a
    # stable law (slowest pole 1.6 1/s) does not amplify them; 1e-9 m is 10^4 such ulps
    e = big.e_m
    assert np.allclose(e[0], (-OFFSET_M[0], -OFFSET_M[1]), rtol=0, atol=1e-12)
    assert np.abs(e - e[:, :1]).max() < 1e-9
    # the estimates integrate those errors' rates (Eqs. 45-48, gains p <= 2.25 1/s, 2 s):
    # the same rounding, within the same 1e-9
    assert np.abs(big.theta - big.theta[:, :1]).max() < 1e-9


def test_theorem_1_holds_for_every_follower_of_500(runs):
    res = runs[500][0]
    v = res.lyapunov  # V_n (Eq. 54), (T, 499)
    # V_dot = -(c - p) |e_dot|^2 - k p |e|^2 <= 0 (Eq. 59): V_n falls at every logged step
    assert (res.lyapunov_rate <= 0.0).all()
    assert (np.diff(v, axis=0) < 0.0).all()
    # and the error decays: after 2 s it is below 5 % of its start for every follower. The
    # closed form of e_dd + c e_d + k e = 0 (exact estimates; poles -1.6 and -22.4 1/s)
    # gives 4.3 %; the rest of the 5 % allows for the estimates' transient (measured: 3.4 %)
    e0 = np.linalg.norm(res.e_m[0], axis=1)
    e_end = np.linalg.norm(res.e_m[-1], axis=1)
    assert (e_end < 0.05 * e0).all()
