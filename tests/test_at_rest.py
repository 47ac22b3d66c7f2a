"""A fleet at rest (issue 14): what a stopped leader broadcasts, and the true formation error.

The point mass stops exactly (stiction, docs/physics.md), so "at rest" below is the
controller's own test, |v| <= REST_SPEED_M_S. Bounds are the issue's: a formation error
below 0.5 % and every rover below 0.01 m/s within 10 s of the leader's stop (15 s for the
impassable stop), omega_0 broadcast below 1e-6 rad/s at rest, estimates unchanged at rest.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from coordination_helpers import FLEET, fleet, run

from rover_mj.fleet_laws import REST_SPEED_M_S

TURN_S, STOP_S = 10.0, 20.0  # a 10 s turn at 1 m/s, -0.1 rad/s (10 m radius), then a stop


def _stop_after_turn(shape: str, side: str) -> dict:
    q_n = [2.5, 5.0] if shape == "line" else [0.0, 0.0]
    q_s = [0.0, 0.0] if shape == "line" else [2.5, 5.0]
    sign = -1.0 if side == "left" else 1.0
    return {"name": "stop_after_turn", "physics": {"g_m_s2": 3.7},
            "formation": {"shape": shape, "spacing_m": 2.5, "side": side},
            "rovers": fleet([sign * q for q in q_n], q_s),
            "phases": [{"kind": "turn", "duration_s": TURN_S, "speed_m_s": 1.0,
                        "turn_rate_rad_s": -0.1},
                       {"kind": "stop", "duration_s": STOP_S}]}


def _speeds(r) -> np.ndarray:
    return np.hypot(r.v_m_s[..., 0], r.v_m_s[..., 1])


def _check_rest(r, t_after: float, settle_s: float) -> float:
    """The leader's rest after ``t_after``; asserts the issue's bounds; returns its time."""
    sp = _speeds(r)
    lead_rest = (sp[:, 0] <= REST_SPEED_M_S) & (r.t_s > t_after) & (r.v_cmd_m_s == 0.0)
    assert lead_rest.any(), "the leader never came to rest"
    i0 = int(np.argmax(lead_rest))
    assert lead_rest[i0:].all(), "the leader left its rest"
    t_rest = r.t_s[i0]
    # before the fix, the residual lateral PI force over the 0.05 m/s guard was broadcast
    # as a turn rate of ~0.1 rad/s for the rest of the run
    assert np.abs(r.omega_0_rad_s[i0 + 1:]).max() < 1e-6
    late = r.t_s >= t_rest + settle_s
    assert late.sum() > 1000, "the run goes on well past the settling time"
    assert r.formation_error[late].max() < 5e-3
    assert sp[late].max() < 0.01
    # estimates unchanged while a follower is at rest (its friction is stiction)
    f_rest = sp[:-1, 1:] <= REST_SPEED_M_S
    same = np.all(r.theta[1:] == r.theta[:-1], axis=(2, 3))
    assert f_rest[i0:].sum() > 1000 and np.all(same[f_rest])
    return t_rest


@pytest.mark.parametrize("shape, side", [("line", "right"), ("line", "left"),
                                         ("column", "right")])
def test_a_stop_right_after_a_turn_ends_at_rest_in_formation(shape, side):
    r = run(_stop_after_turn(shape, side), [], TURN_S + STOP_S)
    # the stop follows the turn directly: the leader was turning when it began
    i_stop = int(np.searchsorted(r.t_s, TURN_S))
    assert abs(r.omega_0_rad_s[i_stop - 1] + 0.1) < 0.01
    t_rest = _check_rest(r, TURN_S, 10.0)
    assert t_rest < TURN_S + 4.0  # 1 m/s at 0.5 m/s^2: ~2 s, the PI's tail
    # the leader's PI released its integral: no force at rest
    assert np.all(r.f_desired_n[r.t_s > t_rest + 0.01, 0] == 0.0)


def test_an_impassable_zone_met_mid_turn_stops_the_fleet_in_formation():
    """The leader drives into ground where it saturates at ~0.01 m/s (lambda < 0.02) while
    turning: the impassable event stops the fleet, and it comes to rest in formation."""
    leader = FLEET[0]
    m_g = leader["mass_kg"] * 3.7
    mu = 0.4
    beta = (leader["f_max_n"] - mu * m_g) / (m_g * 0.01)  # v_bar = 0.01 m/s (Eq. 68)
    # 8 m of arc into the clockwise turn round (10, 0) from (0, 0) heading north
    phi = math.pi - 0.8
    centre = [10.0 + 10.0 * math.cos(phi), 10.0 * math.sin(phi)]
    zone = {"name": "mire", "kind": "impassable", "mu": mu, "beta_s_per_m": beta,
            "shape": "circle", "center_m": centre, "radius_m": 1.0}
    sc = _stop_after_turn("line", "right")
    sc["phases"] = [{"kind": "turn", "duration_s": 40.0, "speed_m_s": 1.0,
                     "turn_rate_rad_s": -0.1}]
    r = run(sc, [zone], 40.0)
    ev = [e for e in r.events if e.kind == "impassable"]
    assert len(ev) == 1 and ev[0].rover == "leader"
    assert r.zone[r.t_s >= ev[0].t_s, 0].min() == 1, "stopped on the mire"
    assert r.omega_mission_rad_s[-1] == -0.1, "stopped in the middle of the turn"
    _check_rest(r, ev[0].t_s, 15.0)


def test_the_logged_formation_error_is_on_true_positions_beside_the_perceived_one():
    """Eq. 36 is defined on true positions; followers act on the leader's delayed, lossy
    state. With a 50 ms, 25 %-loss down-link the two differ, and the logged error is the
    one recomputed here from the logged positions, heading and slots (to rounding)."""
    sc = _stop_after_turn("line", "right")
    sc["comms"] = {"leader_to_followers": {"delay_s": 0.05, "drop_probability": 0.25}}
    sc["seed"] = 7
    sc["phases"] = [{"kind": "straight", "duration_s": 3.0, "speed_m_s": 1.0},
                    {"kind": "turn", "duration_s": 5.0, "turn_rate_rad_s": 0.12},
                    {"kind": "turn", "duration_s": 5.0, "turn_rate_rad_s": -0.12}]
    r = run(sc, [], 13.0)
    psi = r.heading_rad[:, 0]
    s0 = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    n0 = np.stack([-s0[:, 1], s0[:, 0]], axis=1)
    q = -r.q_n_m[..., None] * n0[:, None] - r.q_s_m[..., None] * s0[:, None]  # Eq. 23
    e = r.xy_m[:, :1] - r.xy_m[:, 1:] + q  # Eq. 32 on the plant's positions
    size_m = 5.0  # L: the farthest slot, 2 x 2.5 m
    true = np.linalg.norm(e, axis=2).sum(axis=1) / size_m  # Eq. 36
    assert np.abs(r.formation_error - true).max() < 1e-12  # from the first step on
    ok = r.t_s > 0.1  # the first message arrives after the delay
    gap = np.abs(r.formation_error_perceived[ok] - r.formation_error[ok])
    assert gap.max() > 2e-3, "the perceived error differs (by 0.2 % of L and more)"
    # followers track the delayed leader: they perceive less error than there is
    assert r.formation_error_perceived[ok].max() < r.formation_error[ok].max()
    # with an ideal link the two are the same number
    sc.pop("comms")
    r = run(sc, [], 4.0)
    assert np.array_equal(r.formation_error, r.formation_error_perceived)


def _edge_run(resume_s: float):
    """follower1 (30 kg, 45 N) on a strip where holding 1 m/s takes 98 % of F_max, speed
    adaptation off: it rides the saturation boundary, dipping in and out of saturation."""
    need = 0.98 * FLEET[1]["f_max_n"] / (FLEET[1]["mass_kg"] * 3.7)  # (mu + beta v) = F / m g
    strip = {"name": "edge", "kind": "saturating", "mu": 0.15, "beta_s_per_m": need - 0.15,
             "shape": "rectangle", "center_m": [2.5, 15.0], "size_m": [3.0, 12.0]}
    sc = {"physics": {"g_m_s2": 3.7}, "formation": {"shape": "line", "spacing_m": 2.5},
          "coordination": {"speed_adaptation": False, "estimate_resume_s": resume_s},
          "rovers": fleet([2.5], [0.0], rovers=FLEET[:2]),
          "phases": [{"kind": "straight", "duration_s": 16.0, "speed_m_s": 1.0}]}
    return run(sc, [strip], 16.0)


def test_estimates_stay_frozen_along_the_saturation_boundary():
    """The paper's rule resumes the estimates on the first unsaturated step: along the
    boundary, 1-3 ms dips let them leak. The dwell (coordination.estimate_resume_s,
    0.25 s by default) resumes them only after 0.25 s unsaturated."""
    paper, dwell = _edge_run(0.0), _edge_run(0.25)
    sat = paper.saturated[:, 1]
    starts = np.flatnonzero(np.diff(sat.astype(int)) == 1) + 1
    ends = np.flatnonzero(np.diff(sat.astype(int)) == -1)
    short = starts[1:][starts[1:] - ends[:len(starts) - 1] <= 10]  # re-saturated within 10 ms
    assert short.size >= 20, "the follower rides the boundary (many short dips)"
    a, b = int(np.flatnonzero(sat)[0]), int(short[-1])  # the episode: first to last re-entry
    assert np.all(paper.zone[a:b + 1, 1] == 1), "on the strip throughout"
    leak = np.ptp(paper.theta[a:b + 2, 0], axis=0).max()
    held = np.ptp(dwell.theta[a:b + 2, 0], axis=0).max()
    assert leak > 3e-3, "with the paper's rule the frozen estimates leak"
    assert held < 1e-3
    # the dwell changes nothing until the first saturation (the same run up to there)
    assert np.array_equal(paper.xy_m[:a + 1], dwell.xy_m[:a + 1])
    # and it is exactly the rule: estimating iff unsaturated for >= 0.25 s (and moving)
    sat = dwell.saturated[:, 1]
    free_s, since = np.zeros(sat.size), np.inf
    for i, s in enumerate(sat):
        since = 0.0 if s else since + 1e-3
        free_s[i] = since
    moving = np.hypot(dwell.v_m_s[:, 1, 0], dwell.v_m_s[:, 1, 1]) > REST_SPEED_M_S
    assert np.array_equal(dwell.estimating[:, 0], ~sat & (free_s >= 0.25 - 1e-9) & moving)


@pytest.mark.parametrize("tau_s", [0.0, 0.3])
def test_a_zero_saturation_delay_raises_the_signal_on_the_first_saturated_step(tau_s):
    """tau_n = 0 (docs/coordination.md): the signal rises on the first step of drive-limited
    saturation, as with tau_n = dt; a longer tau_n delays it by exactly tau_n - dt."""
    strip = {"name": "sand", "kind": "saturating", "mu": 0.3, "beta_s_per_m": 0.28,
             "shape": "rectangle", "center_m": [2.5, 6.0], "size_m": [3.0, 6.0]}

    def onset(tau: float) -> float:
        rovers = fleet([2.5], [0.0], rovers=FLEET[:2])
        rovers[1]["saturation_delay_s"] = tau
        sc = {"physics": {"g_m_s2": 3.7}, "formation": {"shape": "line", "spacing_m": 2.5},
              "rovers": rovers,
              "phases": [{"kind": "straight", "duration_s": 8.0, "speed_m_s": 1.0}]}
        r = run(sc, [strip], 8.0)
        return min(e.t_s for e in r.events if e.kind == "saturation_reported")

    dt = 1e-3
    if tau_s == 0.0:
        assert onset(0.0) == onset(dt)
    else:
        assert abs(onset(tau_s) - onset(0.0) - (tau_s - dt)) < dt / 2
