"""Rigid formations (Sec. III, Eqs. 21-25): slots, q and its rates, load-time feasibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
from control_helpers import PAPER_F1, PAPER_F2, fleet
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_mj.errors import InputError
from rover_mj.formations import FEASIBLE_FORCE_FRACTION, check_feasible, rigid_q, slots
from rover_mj.scenario import Formation, scenario_from_dict

EPS = np.finfo(float).eps


# ------------------------------------------------------------------------------------------
# slots
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 5, 20])
def test_line_right_and_left(n):
    j = np.arange(1, n + 1)
    q_n, q_s = slots(Formation(shape="line", spacing_m=2.5, side="right"), n)
    assert np.array_equal(q_n, 2.5 * j) and np.array_equal(q_s, np.zeros(n))  # Eq. 24
    q_n, q_s = slots(Formation(shape="line", spacing_m=1.5, side="left"), n)
    assert np.array_equal(q_n, -1.5 * j) and np.array_equal(q_s, np.zeros(n))


@pytest.mark.parametrize("n", [1, 3, 20])
def test_column_is_behind_the_leader(n):
    q_n, q_s = slots(Formation(shape="column", spacing_m=2.0), n)
    assert np.array_equal(q_n, np.zeros(n)) and np.array_equal(q_s, 2.0 * np.arange(1, n + 1))  # Eq. 25


@pytest.mark.parametrize("half_angle", [30.0, 45.0, 60.0])
def test_wedge_alternates_arms_and_keeps_spacing_along_each_arm(half_angle):
    n, s = 7, 2.0
    q_n, q_s = slots(Formation(shape="wedge", spacing_m=s, wedge_half_angle_deg=half_angle), n)
    a = math.radians(half_angle)
    # followers 1, 3, 5, 7 on the right arm (Q_N > 0), 2, 4, 6 on the left, rank 1, 1, 2, 2, ...
    assert np.all(q_n[0::2] > 0) and np.all(q_n[1::2] < 0)
    rank = np.array([1, 1, 2, 2, 3, 3, 4])
    np.testing.assert_allclose(np.abs(q_n), rank * s * math.sin(a), rtol=4 * EPS)
    np.testing.assert_allclose(q_s, rank * s * math.cos(a), rtol=4 * EPS)
    # mirror pairs, and each arm is a straight line of slots s apart starting s from the leader
    np.testing.assert_array_equal(q_n[0:6:2], -q_n[1:6:2])
    for arm in (q_n[0::2], q_n[1::2]):
        idx = np.flatnonzero(np.isin(q_n, arm))
        pts = np.c_[np.r_[0.0, q_n[idx]], np.r_[0.0, q_s[idx]]]
        np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), s, rtol=1e-14)


def test_general_passes_slots_through():
    fm = Formation(shape="general", q_n_m=(1.0, -2.0, 0.0), q_s_m=(0.5, 3.0, -4.0))
    q_n, q_s = slots(fm, 3)
    assert np.array_equal(q_n, [1.0, -2.0, 0.0]) and np.array_equal(q_s, [0.5, 3.0, -4.0])


def test_zero_followers_is_fine():
    q_n, q_s = slots(Formation(), 0)
    assert q_n.shape == (0,) and q_s.shape == (0,)


@pytest.mark.parametrize("shape", ["line", "column", "wedge"])
@pytest.mark.parametrize("spacing", [0.0, -1.0])
def test_bad_spacing_refused(shape, spacing):
    with pytest.raises(InputError) as ei:
        slots(Formation(shape=shape, spacing_m=spacing), 2, "f.toml", "formation")
    assert ei.value.key == "formation.spacing_m" and ei.value.file == "f.toml"


@pytest.mark.parametrize("angle", [0.0, 90.0, -10.0, 120.0])
def test_bad_wedge_angle_refused(angle):
    with pytest.raises(InputError) as ei:
        slots(Formation(shape="wedge", wedge_half_angle_deg=angle), 2)
    assert ei.value.key == "formation.wedge_half_angle_deg"


@pytest.mark.parametrize("q_n,q_s", [((1.0,), (1.0, 2.0)), ((1.0, 2.0), (1.0,)),
                                     ((1.0, 2.0, 3.0), (0, 0, 0))])
def test_general_wrong_lengths_refused(q_n, q_s):
    with pytest.raises(InputError, match="one entry per follower"):
        slots(Formation(shape="general", q_n_m=q_n, q_s_m=q_s), 2)


def test_shared_slot_refused():
    with pytest.raises(InputError, match="followers 1 and 3 share a slot"):
        slots(Formation(shape="general", q_n_m=(1.0, 2.0, 1.0), q_s_m=(0.0, 0.0, 0.0)), 3)


def test_slot_at_the_leader_refused():
    with pytest.raises(InputError, match="coincides with the leader"):
        slots(Formation(shape="general", q_n_m=(1.0, 0.0), q_s_m=(0.0, 0.0)), 2)


def test_bad_formation_refused_when_the_scenario_loads():
    d = {"rovers": fleet([PAPER_F1, PAPER_F2], 90.0, [2.5, 5.0]),
         "formation": {"shape": "general", "q_n_m": [2.5, 2.5], "q_s_m": [0.0, 0.0]}}
    with pytest.raises(InputError, match="share a slot"):
        scenario_from_dict(d)


# ------------------------------------------------------------------------------------------
# rigid_q: q = -Q_N n0 - Q_S s0 and its exact rates
# ------------------------------------------------------------------------------------------

Q_N = np.array([2.5, 5.0, 0.0, -3.0, 1.2])
Q_S = np.array([0.0, 0.0, 4.0, 2.0, -0.7])


def test_q_conventions_facing_north():
    # heading north: s0 = (0, 1), n0 = (-1, 0); Q_N > 0 is EAST of the leader, Q_S > 0 SOUTH
    f = Q_N.size
    q, q_d, q_dd = rigid_q(Q_N, Q_S, np.full(f, math.pi / 2), np.zeros(f), np.zeros(f))
    np.testing.assert_allclose(q, np.c_[Q_N, -Q_S], atol=8 * EPS * 5.0)
    assert np.array_equal(q_d, np.zeros((f, 2))) and np.array_equal(q_dd, np.zeros((f, 2)))


def _q_at(t, psi0, w, a):
    """q(t) for the leader heading psi(t) = psi0 + w t + a t^2 / 2."""
    f = Q_N.size
    psi = psi0 + w * t + 0.5 * a * t * t
    return rigid_q(Q_N, Q_S, np.full(f, psi), np.full(f, w + a * t), np.full(f, a))


@settings(max_examples=60, deadline=None)
@given(psi0=st.floats(-math.pi, math.pi), w=st.floats(-1.0, 1.0), a=st.floats(-2.0, 2.0),
       t=st.floats(0.0, 3.0))
def test_rigid_q_rates_equal_numerical_derivatives(psi0, w, a, t):
    q_mag = np.hypot(Q_N, Q_S)[:, None]
    q, q_d, q_dd = _q_at(t, psi0, w, a)
    # |q| is the slot distance whatever the heading
    np.testing.assert_allclose(np.linalg.norm(q, axis=1, keepdims=True), q_mag, rtol=1e-14)
    # Bounds on the derivatives of q(t) = |Q| e^{i psi(t)} over [t - h, t + h] (Faa di Bruno,
    # psi''' = 0): |q'''| <= |Q| (|w|^3 + 3 |w| |a|), |q''''| <= |Q| (w^4 + 6 w^2 |a| + 3 a^2).
    h = 1e-4
    wm = abs(w + a * t) + abs(a) * h
    d3 = q_mag * (wm**3 + 3 * wm * abs(a))
    d4 = q_mag * (wm**4 + 6 * wm**2 * abs(a) + 3 * a * a)
    psi_mag = abs(psi0) + abs(w) * (t + h) + abs(a) * (t + h) ** 2 + 1.0
    # round-off of q: a few ulp of |Q| per component, plus |Q| times the ulp of psi
    rq = 8 * EPS * q_mag * psi_mag
    qp, qdp, _ = _q_at(t + h, psi0, w, a)
    qm, qdm, _ = _q_at(t - h, psi0, w, a)
    # central first difference: truncation h^2/6 max|f'''|, round-off 2 rq / (2 h)
    tol_d = h * h / 6 * d3 + rq / h
    assert np.all(np.abs((qp - qm) / (2 * h) - q_d) <= tol_d)
    # q_dd against the central difference of q_dot (as rigid_q computes it from omega(t +- h))
    rqd = 8 * EPS * q_mag * (wm + 1.0) * psi_mag
    assert np.all(np.abs((qdp - qdm) / (2 * h) - q_dd) <= h * h / 6 * d4 + rqd / h)
    # and against the second central difference of q itself (h^2/12 max|f''''|, 4 rq / h^2)
    h2 = 1e-3
    qp2, _, _ = _q_at(t + h2, psi0, w, a)
    qm2, _, _ = _q_at(t - h2, psi0, w, a)
    wm2 = abs(w + a * t) + abs(a) * h2
    d4b = q_mag * (wm2**4 + 6 * wm2**2 * abs(a) + 3 * a * a)
    second = (qp2 - 2 * q + qm2) / (h2 * h2)
    assert np.all(np.abs(second - q_dd) <= h2 * h2 / 12 * d4b + 4 * rq / (h2 * h2))


def test_rigid_q_without_omega_dot_is_wrong():
    # the omega0_dot terms are needed (PAPER-NOTES): with a != 0 dropping them misses Q_N a
    psi0, w, a, t, h = 0.3, 0.2, 1.0, 0.5, 1e-4
    _, qdp, _ = _q_at(t + h, psi0, w, a)
    _, qdm, _ = _q_at(t - h, psi0, w, a)
    f = Q_N.size
    _, _, q_dd0 = rigid_q(Q_N, Q_S, np.full(f, psi0 + w * t + 0.5 * a * t * t),
                          np.full(f, w + a * t), np.zeros(f))
    miss = np.linalg.norm((qdp - qdm) / (2 * h) - q_dd0, axis=1)
    np.testing.assert_allclose(miss, np.hypot(Q_N, Q_S) * abs(a), rtol=1e-6)


# ------------------------------------------------------------------------------------------
# check_feasible (runs when a scenario loads)
# ------------------------------------------------------------------------------------------

LIGHT = {"mass_kg": 15.0, "f_max_n": 30.0, "k_s2": 16.0, "c_s1": 16.0, "p_s1": 1.0}


def _scenario(followers, q_n, q_s=None, formation=None, phases=None, psi=90.0, leader=None):
    return {"rovers": fleet(followers, psi, q_n, q_s, leader=leader),
            "formation": formation or {"shape": "line", "spacing_m": 2.5},
            "phases": phases or [{"kind": "straight", "duration_s": 5.0, "speed_m_s": 1.0}]}


def test_twenty_followers_cannot_turn_right_around_a_ten_metre_radius():
    q_n = 2.5 * np.arange(1, 21)
    phases = [{"kind": "straight", "duration_s": 5.0, "speed_m_s": 1.0},
              {"kind": "turn", "duration_s": 10.0, "turn_rate_rad_s": -0.1}]
    d = _scenario([LIGHT] * 20, q_n, phases=phases)
    with pytest.raises(InputError) as ei:
        scenario_from_dict(d)
    # the turn centre is v/omega = 10 m to the right: follower 4 (Q_N = 10 m) would stop
    assert ei.value.key == "phases[1]"
    assert "'follower4'" in ei.value.message and "backwards" in ei.value.message
    assert "10.00 m" in ei.value.message
    # the same fleet driving straight, or with 3 followers (Q_N <= 7.5 m), is accepted
    scenario_from_dict(_scenario([LIGHT] * 20, q_n, phases=phases[:1]))
    scenario_from_dict(_scenario([LIGHT] * 3, q_n[:3], phases=phases))


def test_slot_beyond_the_turn_centre_refused_by_check_feasible():
    # radius 4 m to the right (1 m/s, -0.25 rad/s): the second slot (Q_N = 5 m) moves backwards
    phases = [{"kind": "turn", "duration_s": 5.0, "turn_radius_m": 4.0, "turn_direction": "right",
               "speed_m_s": 1.0}]
    d = _scenario([LIGHT, LIGHT], [2.5, 5.0], phases=phases)
    with pytest.raises(InputError) as ei:
        scenario_from_dict(d)
    assert "'follower2'" in ei.value.message and "4.00 m" in ei.value.message
    # turning left the same slots are ahead of the centre: accepted
    phases[0]["turn_direction"] = "left"
    sc = scenario_from_dict(_scenario([LIGHT, LIGHT], [2.5, 5.0], phases=phases))
    check_feasible(sc, "x.toml")  # idempotent, no error


def _need_n(m, v, w, mu=0.1, beta=0.07, g=3.7):
    """Force for steady motion at slot speed v and turn rate w: friction along, m w v across."""
    return math.hypot((mu + beta * v) * m * g, m * w * v)


@pytest.mark.parametrize("turn", [0.0, 0.2])
def test_force_limit_is_ninety_percent_of_f_max(turn):
    # a 30 kg follower at Q_N = 2.5 m; the slot speed is 1 + omega Q_N
    v = 1.0 + turn * 2.5
    need = _need_n(30.0, v, turn)
    phases = [{"kind": "turn" if turn else "straight", "duration_s": 5.0, "speed_m_s": 1.0,
               **({"turn_rate_rad_s": turn} if turn else {})}]
    ok = dict(PAPER_F1, f_max_n=need / FEASIBLE_FORCE_FRACTION * (1 + 1e-6))
    bad = dict(PAPER_F1, f_max_n=need / FEASIBLE_FORCE_FRACTION * (1 - 1e-6))
    scenario_from_dict(_scenario([ok], [2.5], phases=phases))
    with pytest.raises(InputError) as ei:
        scenario_from_dict(_scenario([bad], [2.5], phases=phases))
    msg = ei.value.message
    assert "'follower1'" in msg and "F_max" in msg and f"{need:.1f} N" in msg
    assert ei.value.key == "phases[0]"


def test_force_limit_uses_the_terrain_map_default_zone(tmp_path):
    # the same follower is feasible on easy default ground, refused if the default is difficult
    need_easy = _need_n(30.0, 1.0, 0.0)
    f1 = dict(PAPER_F1, f_max_n=need_easy / FEASIBLE_FORCE_FRACTION * 1.01)
    for mu, beta, fine in [(0.1, 0.07, True), (0.2, 0.14, False)]:
        path = tmp_path / f"map_{mu}.toml"
        path.write_text(f'[default]\nname = "ground"\nkind = "easy"\nmu = {mu}\nbeta_s_per_m = {beta}\n')
        d = dict(_scenario([f1], [2.5]), terrain_map=str(path))
        if fine:
            scenario_from_dict(d)
        else:
            with pytest.raises(InputError, match="follower1"):
                scenario_from_dict(d)


def test_leader_needs_its_force_too():
    leader = {"mass_kg": 45.0, "f_max_n": 0.5 * _need_n(45.0, 1.0, 0.0) / FEASIBLE_FORCE_FRACTION}
    with pytest.raises(InputError, match="'leader'"):
        scenario_from_dict(_scenario([LIGHT], [2.5], leader=leader))


def test_feasible_wedge_accepted():
    # 6 followers in a 45 deg wedge 2 m apart, turning both ways at 0.1 rad/s at 1 m/s:
    # |Q_N| <= 3 * 2 * sin 45 = 4.24 m < 10 m from the centre, slot speeds <= 1.43 m/s
    phases = [{"kind": "straight", "duration_s": 3.0, "speed_m_s": 1.0},
              {"kind": "turn", "duration_s": 3.0, "turn_rate_rad_s": 0.1},
              {"kind": "turn", "duration_s": 3.0, "turn_rate_rad_s": -0.1},
              {"kind": "stop"}]
    fm = {"shape": "wedge", "spacing_m": 2.0, "wedge_half_angle_deg": 45.0}
    q_n, q_s = slots(Formation(shape="wedge", spacing_m=2.0, wedge_half_angle_deg=45.0), 6)
    sc = scenario_from_dict(_scenario([LIGHT] * 6, q_n, q_s, formation=fm, phases=phases))
    assert len(sc.rovers) == 7
    # and the same wedge turning at 0.3 rad/s (centre 3.3 m away, inside the wedge) is refused
    phases[1]["turn_rate_rad_s"] = 0.3
    phases[2]["turn_rate_rad_s"] = -0.3
    with pytest.raises(InputError, match="backwards"):
        scenario_from_dict(_scenario([LIGHT] * 6, q_n, q_s, formation=fm, phases=phases))
