"""Controllers against the paper's theory: Theorem 1 (Eqs. 52-59), the leader PI (Eq. 29),
estimation halted while saturated (Sec. VI.A), load-time refusals, and the pure laws.

Tolerances are derived in the comments next to each assertion; the simulator runs at
dt = 1 ms with forward (semi-implicit) Euler for the plant and forward Euler for the
estimators, so every continuous-time identity holds per step up to O(dt^2) terms whose
size is computed from the logged data (see control_helpers.lyapunov_step_bound).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from control_helpers import (
    DIFFICULT,
    DT,
    EASY,
    PAPER_F1,
    PAPER_F2,
    PAPER_LEADER,
    SATURATING,
    G,
    band,
    fleet,
    index_at,
    lyapunov_step_bound,
    nominal_tracks,
    patch_terrain,
    slot_xy,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_mj import scenario as scenario_mod
from rover_mj.errors import InputError
from rover_mj.fleet_laws import REST_SPEED_M_S
from rover_mj.formations import rigid_q, slots
from rover_mj.laws.follower import (
    estimator_rates,
    estimators,
    follower_adaptive,
    formation_error,
    lyapunov,
    tracking_errors,
)
from rover_mj.laws.leader import leader_pi
from rover_mj.scenario import Formation, scenario_from_dict
from rover_mj.sim import Simulation
from rover_mj.terrain import terrain_from_dict

EPS = np.finfo(float).eps
FORMATION_TOL = 1e-3  # 0.1 % formation error (Eq. 36), the convergence target


def _no_speed_adaptation() -> dict:
    """Scenario keys that switch the leader's speed regulator off, if the loader has them."""
    coord = getattr(scenario_mod, "Coordination", None)
    if coord is not None and "speed_adaptation" in {f.name for f in dataclasses.fields(coord)}:
        return {"coordination": {"speed_adaptation": False}}
    return {}


def _gains(gains):
    """Follower dicts (paper fleet masses and limits) with the paper's or the given (k, c, p)."""
    f1, f2 = dict(PAPER_F1), dict(PAPER_F2)
    if gains is not None:
        for f in (f1, f2):
            f.update(k_s2=float(gains[0]), c_s1=float(gains[1]), p_s1=float(gains[2]))
    return [f1, f2]


def _kcp(followers):
    return tuple(np.array([f[key] for f in followers]) for key in ("k_s2", "c_s1", "p_s1"))


# ==========================================================================================
# 1. Theorem 1 on piecewise-constant terrain, no saturation (Eqs. 52-59)
# ==========================================================================================
#
# The paper fleet in a line (Q_N = 2.5, 5 m) at 1 m/s, heading 45 deg, estimates starting at
# the easy-ground truth (V_n = 0). Disturbances, each followed by a quiet window:
#   t ~ 2.5 s   the leader drives onto a difficult patch (mu, beta 0.1, 0.07 -> 0.2, 0.14)
#               that lies along its track until the end                      (window 7 s)
#   9.5-11.5 s  ramped turn at +0.1 rad/s (heading 45 -> 56.5 deg), ramp-out to 12.5 s
#   t ~ 14 s    follower 2 drives onto its own difficult patch (to the end)  (window 7.5 s)
#   21.5-23.5 s ramped turn at -0.1 rad/s (heading back to 45 deg), ramp-out to 24.5 s
# Follower 1 stays on easy ground: on difficult ground it would need 1.26 of its 1.5 N/kg in
# steady motion and saturates in the transient, which Theorem 1 excludes.

THEOREM_T = 26.0
THEOREM_GAINS = {"paper": None, "k25_c10_p4": (25.0, 10.0, 4.0), "k9_c6_p1": (9.0, 6.0, 1.0)}
Q_LINE = np.array([2.5, 5.0])


def theorem_scenario(gains, psi_deg=45.0, duration_s=THEOREM_T, turns=True, follower_patch=True):
    followers = _gains(gains)
    phases = [{"kind": "straight", "duration_s": duration_s, "speed_m_s": 1.0}]
    if turns:
        phases = [{"kind": "straight", "duration_s": 9.5, "speed_m_s": 1.0},
                  {"kind": "turn", "duration_s": 2.0, "turn_rate_rad_s": 0.1},
                  {"kind": "straight", "duration_s": 10.0},
                  {"kind": "turn", "duration_s": 2.0, "turn_rate_rad_s": -0.1},
                  {"kind": "straight", "duration_s": duration_s - 23.5}]
    sc = scenario_from_dict({"rovers": fleet(followers, psi_deg, Q_LINE),
                             "formation": {"shape": "line", "spacing_m": 2.5}, "phases": phases})
    _, _, xy = nominal_tracks(sc, Q_LINE, np.zeros(2), duration_s)
    i0, i1 = int(round(2.5 / DT)), int(round(14.0 / DT))
    patches = [("leader_patch", DIFFICULT, band(xy[i0:, 0], 0.8))]
    if follower_patch:
        patches.append(("follower2_patch", DIFFICULT, band(xy[i1:, 2], 0.8)))
    return sc, patch_terrain(patches), followers


@pytest.fixture(scope="module", params=list(THEOREM_GAINS))
def theorem_run(request):
    sc, tm, followers = theorem_scenario(THEOREM_GAINS[request.param])
    r = Simulation(sc, terrain=tm).run(THEOREM_T, log_every=1)  # every step: V check
    k, c, p = _kcp(followers)
    # preconditions of Theorem 1 and of the scenario
    assert not r.saturated[:, 1:].any(), "a follower saturated: Theorem 1 does not apply"
    assert set(np.unique(r.zone[:, 0])) == {0, 1}  # the leader enters its patch ...
    assert set(np.unique(r.zone[:, 1])) == {0}  # ... follower 1 never leaves easy ground
    assert set(np.unique(r.zone[:, 2])) == {0, 2}  # ... follower 2 enters its own patch
    return {"r": r, "k": k, "c": c, "p": p, "name": request.param}


def _zone_change_rows(r) -> np.ndarray:
    """Rows i such that the terrain under some rover differs between rows i and i + 1."""
    return np.flatnonzero(np.any(np.diff(r.zone, axis=0) != 0, axis=1))


def _constant_terrain_segments(r) -> list[tuple[int, int]]:
    """Row ranges [a, b] (inclusive) over which the terrain under every rover is constant."""
    zc = _zone_change_rows(r)
    return list(zip(np.r_[0, zc + 1], np.r_[zc, len(r.t_s) - 1], strict=True))


def test_theorem1_v_never_increases_beyond_the_discretisation(theorem_run):
    r, k, c, p = (theorem_run[x] for x in "rkcp")
    dV, bound, valid = lyapunov_step_bound(r, k, c, p, Q_LINE, np.zeros(2), PAPER_LEADER["mass_kg"])
    # Between zone changes, every step's increase of V_n must be explained by the
    # discretisation alone: dV <= dt V_dot (<= 0) + 0.5 |dx|^2_P + 2 * (one-step local error
    # of each semi-implicit/forward-Euler term) + round-off (derivation in the helper). All of
    # it is O(dt^2) per step, while a wrong law or estimator shows up at O(dt). Checked by
    # patching the laws (first 14 s, paper gains): omega0_dot dropped from q_dd, the sign of
    # Eq. 46 flipped, 0.9 c_n in Eq. 38, p_n / 2 in Eqs. 45-48, q_dd 5 % too large and Eq. 47
    # scaled by 0.9 break it on 2631, 10021, 1891, 10685, 197 and 1033 steps (fewest follower).
    bad = valid[:, None] & (dV > bound)
    assert not bad.any(), f"V rose beyond discretisation at t = {r.t_s[:-1][bad.any(axis=1)][:5]}"
    # V does rise on some steps (by O(dt^2): e.g. the first step after a zone change, where
    # dV = 0.5 dt^2 |e_dd|^2 ~ 2e-7 with e_dd = the new Eq. 52 forcing ~ 0.6 m/s^2)
    assert dV[valid].max() > 0.0
    # over each interval between zone changes V ends lower than it started
    # (strictly, where V is above round-off level: V ~ 1e-12 means |e| ~ 1e-7 m)
    for a, b in _constant_terrain_segments(r):
        above = r.lyapunov[a] > 1e-12
        if b - a >= 100 and above.any():
            assert np.all(r.lyapunov[b][above] < r.lyapunov[a][above])


def test_theorem1_v_jumps_only_by_the_terrain_term_on_zone_changes(theorem_run):
    r, k, c, p = (theorem_run[x] for x in "rkcp")
    g = G
    _, bound, _ = lyapunov_step_bound(r, k, c, p, Q_LINE, np.zeros(2), PAPER_LEADER["mass_kg"])
    rows = _zone_change_rows(r)
    assert rows.size >= 2  # the leader's and follower 2's patches
    jumped = 0
    for i in rows:
        # V's terrain term 0.5 g sum (truth - theta)^2 (Eqs. 41-44, 54) with the truth of row
        # i + 1 minus the same with the truth of row i, at the estimates of row i + 1
        th = r.theta[i + 1]  # (F, 4, 2)
        F = th.shape[0]

        def term(row, th=th, F=F):
            truth = np.stack([r.mu[row, 1:], np.full(F, r.mu[row, 0]), r.beta_s_per_m[row, 1:],
                              np.full(F, r.beta_s_per_m[row, 0])], axis=1)[:, :, None]
            return 0.5 * g * ((truth - th) ** 2).sum(axis=(1, 2))

        expected = term(i + 1) - term(i)
        dV = r.lyapunov[i + 1] - r.lyapunov[i]
        # the rest of that step's change is its ordinary evolution under the old truth,
        # bounded like any other step: |dt V_dot| + the discretisation terms of the bound
        rest = DT * np.abs(r.lyapunov_rate[i]) + (bound[i] - DT * r.lyapunov_rate[i])
        np.testing.assert_array_less(np.abs(dV - expected), rest)
        jumped += int(np.any(np.abs(expected) > 1e-3))
    assert jumped >= 2  # both patch entries make V jump (by ~0.05: the truth moved by 0.1, 0.07)


def test_theorem1_analytic_rate_is_nonpositive_and_consistent(theorem_run):
    r, k, c, p = (theorem_run[x] for x in "rkcp")
    rate = r.lyapunov_rate
    assert np.all(rate <= 0.0)  # Eq. 59 with 0 < p_n < c_n, k_n > 0
    # Eq. 59 from the logged errors: -(c - p)|e_dot|^2 - k p |e|^2 (a few ulp of each term)
    ee = (r.e_m ** 2).sum(-1)
    dd = (r.e_dot_m_s ** 2).sum(-1)
    expected = -(c - p) * dd - k * p * ee
    np.testing.assert_allclose(rate, expected, rtol=1e-13, atol=1e-300)
    # the logged rate is the derivative of the logged V, step by step: between zone changes
    # |V_{k+1} - V_k - dt V_dot_k| <= 0.5 |dx|^2_P + 2 * local error + round-off (the same
    # decomposition as above, now two-sided: the first-order part grad V . m_k is bounded in
    # magnitude). A V_dot formula off by a factor would fail it on every dissipating step.
    dV, bound, valid = lyapunov_step_bound(r, k, c, p, Q_LINE, np.zeros(2), PAPER_LEADER["mass_kg"])
    disc = bound - DT * rate[:-1]  # >= 0: the discretisation allowance of each step
    assert np.all(np.abs(dV - DT * rate[:-1])[valid] <= disc[valid])
    # the check has teeth: the dissipation dt |V_dot| exceeds the allowance on many steps
    assert np.mean((DT * np.abs(rate[:-1]) > disc)[valid]) > 0.2


def _disturbances(r, ramp_s=1.0):
    """(start, end, kind) of each disturbance: zone changes (instants), turns with their ramps."""
    ev = [(r.t_s[i + 1], r.t_s[i + 1], "zone") for i in _zone_change_rows(r)]
    w = r.omega_mission_rad_s
    starts = r.t_s[1:][np.diff(w) != 0]
    # a turn is one disturbance, from its start to the end of the ramp back to straight
    for t0, t1 in zip(starts[0::2], starts[1::2], strict=True):
        ev.append((t0, t1 + ramp_s, "turn"))
    return sorted(ev)


def test_theorem1_formation_converges_after_each_disturbance(theorem_run):
    r = theorem_run["r"]
    ev = _disturbances(r)
    assert [kind for *_, kind in ev] == ["zone", "turn", "zone", "turn"]
    fe = r.formation_error
    for (t0, t1, kind), nxt in zip(ev, [e[0] for e in ev[1:]] + [r.t_s[-1]], strict=True):
        a, b = index_at(r.t_s, t1), index_at(r.t_s, nxt)
        # the convergence claim is made with the fleet heading 30-60 deg from the axes, where
        # both per-axis estimators (Eq. 40) are excited (|cos|, |sin| >= 0.5)
        heading = np.degrees(r.heading_rad[a:b])
        assert np.all((heading > 30.0) & (heading < 60.0))
        win = fe[a:b]
        # < 0.1 % before the next disturbance (the quiet windows are 1.5-7.5 s long, so
        # within 30 s) and from then on until it
        assert win[-1] < FORMATION_TOL, f"{theorem_run['name']}: e_formation >= 0.1 % after {t0:.2f} s"
        above = np.flatnonzero(win >= FORMATION_TOL)
        t_conv = r.t_s[a + above[-1] + 1] - t1 if above.size else 0.0
        assert t_conv <= min(30.0, nxt - t1)
        if kind == "zone":
            # the terrain change did disturb the formation: well above 0.1 % right after it
            assert fe[index_at(r.t_s, t0):a + 3000].max() > 1.5 * FORMATION_TOL


@pytest.fixture(scope="module")
def near_axis_run():
    # heading 80 deg: the X-axis estimators see cos(80 deg) = 0.17 of the excitation
    sc, tm, followers = theorem_scenario(None, psi_deg=80.0, duration_s=12.0, turns=False,
                                         follower_patch=False)
    r = Simulation(sc, terrain=tm).run(12.0, log_every=1)
    assert not r.saturated[:, 1:].any()
    assert set(np.unique(r.zone[:, 0])) == {0, 1} and not r.zone[:, 1:].any()
    return r, followers


def test_theorem1_near_an_axis_v_falls_and_the_error_decreases(near_axis_run):
    r, followers = near_axis_run
    k, c, p = _kcp(followers)
    dV, bound, valid = lyapunov_step_bound(r, k, c, p, Q_LINE, np.zeros(2), PAPER_LEADER["mass_kg"])
    assert not (valid[:, None] & (dV > bound)).any()
    jump = _zone_change_rows(r)[0] + 1
    V = r.lyapunov
    assert np.all(V[-1] < 0.8 * V[jump])  # V falls after the jump
    # the error envelope decreases: sampled every 2 s after the transient peak, strictly
    fe = r.formation_error
    peak = jump + int(np.argmax(fe[jump:]))
    samples = [fe[index_at(r.t_s, t)] for t in np.arange(r.t_s[peak] + 2.0, 12.0, 2.0)]
    assert len(samples) >= 3
    assert all(b < a for a, b in zip(samples[:-1], samples[1:], strict=False))
    assert samples[-1] < 0.5 * fe[peak]
    # the slow part is the barely excited X axis: by the end it carries most of the error
    assert np.all(np.abs(r.e_m[-1, :, 0]) > np.abs(r.e_m[-1, :, 1]))


# ==========================================================================================
# 2. Larger fleets: 2, 5 and 20 followers in line, column and wedge
# ==========================================================================================
#
# Light followers (15 kg, 30 N, k = c = 16, p = 1) whose estimates start at HALF the easy
# truth (V_n(0) = g/2 * 2 axes * (2 * 0.05^2 + 2 * 0.035^2) = 0.02757). In straight motion at
# equal velocities the estimate errors cancel in Eq. 52; a ramped turn makes the slots' speeds
# differ from the leader's and excites them. Turn rates keep every slot's force below F_max
# (the 20-follower line is 20 m wide: 0.02 rad/s keeps Q_N omega0_dot <= 0.6 m/s^2).

LIGHT_WRONG = dict(PAPER_F2, mu_hat0=0.05, beta_hat0_s_per_m=0.035)
FLEETS = [(2, "line", 2.5, 0.1), (5, "line", 2.0, 0.05), (20, "line", 1.0, 0.02),
          (2, "column", 2.5, 0.1), (5, "column", 2.0, 0.1), (20, "column", 1.0, 0.05),
          (2, "wedge", 2.5, 0.1), (5, "wedge", 2.0, 0.1), (20, "wedge", 1.0, 0.05)]


@pytest.mark.parametrize("nf,shape,spacing,omega", FLEETS,
                         ids=[f"{n}-{s}" for n, s, _, _ in FLEETS])
def test_fleet_formations_bounded_and_converging(nf, shape, spacing, omega):
    fm = {"shape": shape, "spacing_m": spacing}
    q_n, q_s = slots(Formation(**fm), nf)
    sc = scenario_from_dict({
        "rovers": fleet([LIGHT_WRONG] * nf, 45.0, q_n, q_s), "formation": fm,
        "shaping": {"accel_m_s2": 1.0, "turn_ramp_s": 1.0},
        "phases": [{"kind": "straight", "duration_s": 1.5, "speed_m_s": 1.0},
                   {"kind": "turn", "duration_s": 2.0, "turn_rate_rad_s": omega},
                   {"kind": "straight", "duration_s": 4.0}]})
    # every step is logged: the per-step V check needs it (7.5 s, < 1 s of wall time each)
    r = Simulation(sc).run(7.5, log_every=1)
    assert not r.saturated.any()
    k, c, p = (np.full(nf, LIGHT_WRONG[x]) for x in ("k_s2", "c_s1", "p_s1"))
    V0 = 0.5 * G * 2 * (2 * 0.05**2 + 2 * 0.035**2)
    np.testing.assert_allclose(r.lyapunov[0], V0, rtol=1e-12)
    # Theorem 1 step by step (as in test 1)
    dV, bound, valid = lyapunov_step_bound(r, k, c, p, q_n, q_s, PAPER_LEADER["mass_kg"])
    assert valid.all() and not (dV > bound).any()
    # bounded: V_n <= V_n(0) and 0.5 E^T Gamma E <= V_n give |e_n| <= sqrt(2 V_n(0) / lambda_min)
    gam = np.array([[16.0 + 1.0 * 16.0, 1.0], [1.0, 1.0]])
    lam_min = np.linalg.eigvalsh(gam)[0]
    e_max = np.hypot(r.e_m[..., 0], r.e_m[..., 1]).max(axis=0)
    assert np.all(e_max <= math.sqrt(2 * V0 / lam_min))
    size = np.hypot(q_n, q_s).max()
    fe = r.formation_error
    assert fe.max() <= nf * math.sqrt(2 * V0 / lam_min) / size
    # the turn did excite the errors (the check is not vacuous) ...
    assert fe.max() > 1e-4
    # ... and they converge after it: the slow PD pole of s^2 + 16 s + 16 is 1.07 1/s, so
    # ~4 s after the error peak (~3.5 s, mid-turn) it has decayed well below half
    peak = int(np.argmax(fe))
    assert r.t_s[peak] < 5.0
    assert fe[-1] < 0.5 * fe[peak]
    assert np.all(r.lyapunov[-1] <= V0)


# ==========================================================================================
# 3. Refusals when the scenario loads
# ==========================================================================================


def _line_fleet(n, spacing, followers=None, phases=None):
    q_n = spacing * np.arange(1, n + 1)
    return {"rovers": fleet(followers or [LIGHT_WRONG] * n, 90.0, q_n),
            "formation": {"shape": "line", "spacing_m": spacing},
            "phases": phases or [{"kind": "straight", "duration_s": 2.0, "speed_m_s": 1.0}]}


def test_twenty_followers_turning_on_a_ten_metre_radius_refused():
    phases = [{"kind": "straight", "duration_s": 5.0, "speed_m_s": 1.0},
              {"kind": "turn", "duration_s": 10.0, "turn_rate_rad_s": -0.1}]
    with pytest.raises(InputError) as ei:
        scenario_from_dict(_line_fleet(20, 2.5, phases=phases))
    assert ei.value.key == "phases[1]"
    assert "follower4" in ei.value.message  # Q_N = 10 m: at the turn centre (R = v / omega)


@pytest.mark.parametrize("key,value,gain_text", [
    ("p_s1", 24.0, "p_s1=24.0, c_s1=24.0"),  # p = c: Eq. 49 is strict
    ("p_s1", 30.0, "p_s1=30.0, c_s1=24.0"),
    ("p_s1", 0.0, "p_s1=0.0, c_s1=24.0"),
    ("k_s2", 0.0, "k_s2=0.0"),
    ("k_s2", -4.0, "k_s2=-4.0"),
    ("c_s1", 0.0, "c_s1=0.0"),
    ("c_s1", -1.0, "c_s1=-1.0"),
])
def test_bad_follower_gains_refused_naming_the_follower(key, value, gain_text):
    followers = [dict(PAPER_F1, **{key: value}), dict(PAPER_F2)]
    d = {"rovers": fleet(followers, 90.0, Q_LINE), "formation": {"shape": "line", "spacing_m": 2.5}}
    with pytest.raises(InputError) as ei:
        scenario_from_dict(d, source="mission.toml")
    err = ei.value
    assert err.key == f"rovers[1].{key}" and err.file == "mission.toml"
    assert "'follower1'" in err.message and gain_text in err.message
    assert "mission.toml: rovers[1]." in str(err)
    # the second follower is named when it is the bad one
    d["rovers"][1].update({k: PAPER_F1[k] for k in ("k_s2", "c_s1", "p_s1")})
    d["rovers"][2][key] = value
    d["rovers"][2].update({k2: PAPER_F1[k2] for k2 in ("k_s2", "c_s1", "p_s1") if k2 != key})
    with pytest.raises(InputError) as ei:
        scenario_from_dict(d)
    assert ei.value.key == f"rovers[2].{key}" and "'follower2'" in ei.value.message


def test_good_gains_accepted():
    for k, c, p in [(36.0, 24.0, 2.25), (1e-3, 1e-3, 0.999e-3), (100.0, 30.0, 29.9)]:
        f = dict(PAPER_F1, k_s2=k, c_s1=c, p_s1=p)
        scenario_from_dict({"rovers": fleet([f], 90.0, [2.5])})


# ==========================================================================================
# 4. Estimates frozen, bit for bit, while a follower is saturated (Sec. VI.A)
# ==========================================================================================


@pytest.fixture(scope="module")
def saturation_run():
    # heading north; follower 1 (30 kg, 45 N) meets a saturating patch on its track at
    # y = 3..6 m (steady speed there 0.376 m/s < 1 m/s: it saturates and lags); follower 2
    # starts 1.5 m behind its slot and saturates rushing to it.
    followers = _gains(None)
    rovers = fleet(followers, 90.0, Q_LINE)
    rovers[2]["start_xy_m"] = slot_xy([0.0, -1.5], 90.0, 5.0)
    tm = terrain_from_dict({
        "default": {"name": "easy", "kind": "easy", "mu": EASY[0], "beta_s_per_m": EASY[1]},
        "zones": [{"name": "sand", "kind": "saturating", "mu": SATURATING[0],
                   "beta_s_per_m": SATURATING[1], "shape": "rectangle", "center_m": [2.5, 4.5],
                   "size_m": [1.4, 3.0]}]})
    # the paper's rule: estimates resume on the first unsaturated step (no dwell)
    sc = scenario_from_dict({"rovers": rovers, "formation": {"shape": "line", "spacing_m": 2.5},
                             "coordination": {"estimate_resume_s": 0.0},
                             "phases": [{"kind": "straight", "duration_s": 9.0, "speed_m_s": 1.0}]})
    r = Simulation(sc, terrain=tm).run(9.0, log_every=1)
    return r, followers


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [a, b] (inclusive) of True in a 1-D bool array."""
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1, strict=True))


def test_estimates_exactly_constant_while_saturated(saturation_run):
    r, _ = saturation_run
    sat = r.saturated[:, 1:]
    # estimation runs exactly on the unsaturated steps of each follower that moves (at rest,
    # |v_n| <= REST_SPEED_M_S, friction is stiction and the estimates hold too)
    rest = np.hypot(r.v_m_s[:, 1:, 0], r.v_m_s[:, 1:, 1]) <= REST_SPEED_M_S
    assert np.array_equal(r.estimating, ~(sat | rest))
    assert rest[0].all() and not rest[100:].any(), "the followers start at rest, then move"
    assert np.any(r.zone[:, 1] == 1) and not np.any(r.zone[:, [0, 2]] == 1)
    for f in range(2):
        runs = _runs(sat[:, f])
        # both followers saturate, for a substantial time (not a one-step blip)
        assert sum(b - a + 1 for a, b in runs) >= 300, f"follower {f + 1} hardly saturated"
        for a, b in runs:
            # every step a..b halted the estimates: the estimates logged for steps a..b (those
            # used in them) are all the same, bit for bit (==, no tolerance)
            block = r.theta[a:b + 1, f]
            assert np.all(block == block[0])
            # and the estimates used right after the interval are still those (row b + 1)
            if b + 1 < len(r.t_s):
                assert np.array_equal(r.theta[b + 1, f], block[0])
        # not vacuous: on the unsaturated steps with a nonzero error the estimates do move
        moving = ~sat[:-1, f] & (np.abs(r.e_dot_m_s[:-1, f]).sum(-1) > 1e-6)
        changed = np.any(r.theta[1:, f] != r.theta[:-1, f], axis=(-1, -2))
        assert moving.sum() >= 20 and changed[moving].mean() > 0.99


def test_logged_estimates_are_those_used_in_the_step(saturation_run):
    # Result.theta[i] must be the estimates step i used (its V_n[i] is computed from them),
    # not the ones after step i's update.
    r, followers = saturation_run
    k, c, p = _kcp(followers)
    rows = np.linspace(0, len(r.t_s) - 1, 400).astype(int)
    for i in rows:
        v, v_dot = lyapunov(r.e_m[i], r.e_dot_m_s[i], r.theta[i], r.mu[i, 1:], r.mu[i, :1],
                            r.beta_s_per_m[i, 1:], r.beta_s_per_m[i, :1], k, c, p, G)
        assert np.array_equal(v, r.lyapunov[i]) and np.array_equal(v_dot, r.lyapunov_rate[i])
    # and the estimates evolve by the Euler step of Eqs. 45-48 at the logged state
    psi = r.heading_rad
    for i in rows[rows < len(r.t_s) - 1]:
        s0 = np.array([[math.cos(psi[i, 0]), math.sin(psi[i, 0])]])
        sn = np.c_[np.cos(psi[i, 1:]), np.sin(psi[i, 1:])]
        rates = estimator_rates(r.e_m[i], r.e_dot_m_s[i], p, s0, r.v_m_s[i, :1], sn, r.v_m_s[i, 1:])
        expected = estimators(r.theta[i], rates, ~r.estimating[i], DT)
        np.testing.assert_allclose(r.theta[i + 1], expected, rtol=0, atol=4 * EPS)


# ==========================================================================================
# 5. The leader alone: PI step response (Eq. 29) and anti-windup
# ==========================================================================================


def pi_step_response(t, k_p, k_i, beta_g):
    """Unit-step response of (k_P s + k_I) / (s^2 + (k_P + beta g) s + k_I), closed form.

    Real poles s1, s2 (a^2 > 4 k_I); partial fractions of Y(s) = G(s)/s:
    y = 1 + A1 e^{s1 t} + A2 e^{s2 t}, A_i = (k_P s_i + k_I) / (s_i (s_i - s_j)).
    """
    a = k_p + beta_g
    disc = a * a - 4.0 * k_i
    assert disc > 0.0
    s1, s2 = (-a + math.sqrt(disc)) / 2.0, (-a - math.sqrt(disc)) / 2.0
    a1 = (k_p * s1 + k_i) / (s1 * (s1 - s2))
    a2 = (k_p * s2 + k_i) / (s2 * (s2 - s1))
    return 1.0 + a1 * np.exp(s1 * t) + a2 * np.exp(s2 * t)


def _discrete_pi_step(n, k_p, k_i, beta_g, dt=DT):
    """The same loop as the simulator discretises it: PI with the integral updated first,
    then v_{k+1} = v_k + dt (f_k - beta g v_k) (the constant Coulomb term is cancelled by the
    integral and drops out of a step from steady state)."""
    v, integral, out = 0.0, 0.0, np.empty(n)
    for i in range(n):
        out[i] = v
        err = 1.0 - v
        integral += err * dt
        v += dt * (k_p * err + k_i * integral - beta_g * v)
    return out


def _leader_only(f_max_n, phases, mu, beta, **extra):
    return scenario_from_dict({
        "rovers": [{"name": "leader", **dict(PAPER_LEADER, f_max_n=f_max_n), "start_heading_deg": 30.0}],
        "uniform_mu": mu, "uniform_beta_s_per_m": beta,
        "shaping": {"accel_m_s2": 1e6}, "phases": phases, **extra})


@pytest.mark.parametrize("mu,beta", [EASY, SATURATING], ids=["easy", "saturating"])
def test_leader_speed_steps_follow_the_closed_loop_response(mu, beta):
    # F_max = 200 N (4.4 N/kg) so that friction at 1 m/s on the saturating-patch ground,
    # (0.3 + 0.28) 3.7 = 2.15 N/kg, plus the step's k_P * 0.03 = 0.96 N/kg stays unsaturated
    phases = [{"kind": "straight", "duration_s": 5.0, "speed_m_s": 1.0},
              {"kind": "straight", "duration_s": 3.0, "speed_m_s": 1.03},
              {"kind": "straight", "duration_s": 3.0, "speed_m_s": 1.0}]
    r = Simulation(_leader_only(200.0, phases, mu, beta)).run(11.0, log_every=1)
    v = r.speed_m_s()[:, 0]
    k_p, k_i, bg = PAPER_LEADER["k_p_s1"], PAPER_LEADER["k_i_s2"], beta * G
    n = 3000
    tt = np.arange(n) * DT
    y = pi_step_response(tt, k_p, k_i, bg)
    # Where the 1 % comes from: forward Euler on the fast closed-loop pole (~ -30 1/s,
    # dt * 30 = 0.03) - the exact discrete loop differs from the closed form by 0.67 % of
    # the step (computed here); the start-up's residual before the step is kept < 0.05 %.
    disc_err = np.abs(_discrete_pi_step(n, k_p, k_i, bg) - y).max()
    assert disc_err < 0.008
    for t_step, v_before, dv in [(5.0, 1.0, 0.03), (8.0, 1.03, -0.03)]:
        i = index_at(r.t_s, t_step)
        assert abs(v[i - 1] - v_before) < 5e-4 * abs(dv)  # settled before the step
        assert not r.saturated[i:i + n, 0].any()
        err = v[i:i + n] - (v_before + dv * y)
        assert np.abs(err).max() <= 0.01 * abs(dv)
        # the response is not trivially close: it moves through the whole step
        assert abs(v[i + n - 1] - v_before) > 0.99 * abs(dv)


def test_leader_large_step_saturates_and_anti_windup_limits_overshoot():
    # 0 -> 3 m/s as a true step with the paper's F_max = 90 N (2 N/kg): saturated ~2.4 s
    mu, beta = EASY
    v_t = 3.0
    phases = [{"kind": "straight", "duration_s": 8.0, "speed_m_s": v_t}]
    r = Simulation(_leader_only(90.0, phases, mu, beta, **_no_speed_adaptation())).run(8.0)
    v = r.speed_m_s()[:, 0]
    assert r.saturated[:, 0].sum() * DT > 1.0
    k_p, k_i, g = PAPER_LEADER["k_p_s1"], PAPER_LEADER["k_i_s2"], G
    lin_overshoot = v_t * (pi_step_response(np.arange(0, 5, 1e-4), k_p, k_i, beta * g).max() - 1)
    assert 0.03 * v_t < lin_overshoot < 0.05 * v_t  # ~4 % (PAPER-NOTES)
    # the same saturated PI without conditional integration (plain Eq. 29 + Eq. 30 + the
    # point mass with stiction), in numpy: the integral winds up while saturated
    f_max = PAPER_LEADER["f_max_n"] / PAPER_LEADER["mass_kg"]
    vv, integral, windup = 0.0, 0.0, []
    for _ in range(int(8.0 / DT)):
        windup.append(vv)
        err = v_t - vv
        integral += err * DT
        f = max(-f_max, min(f_max, k_p * err + k_i * integral))
        if vv == 0.0 and abs(f) <= mu * g:
            continue
        vv = max(0.0, vv + DT * (f - (mu + beta * vv) * g))
    windup_overshoot = max(windup) - v_t
    aw_overshoot = v.max() - v_t
    assert windup_overshoot > 5 * lin_overshoot  # windup would be far worse (~55 %)
    assert aw_overshoot < lin_overshoot  # anti-windup: below the unsaturated overshoot
    assert abs(v[-1] - v_t) < 0.005 * v_t  # and it gets there


# ==========================================================================================
# 6. The pure laws (rover_mj/laws)
# ==========================================================================================


def _random_state(rng, nf, shared_leader=True):
    L = 1 if shared_leader else nf
    psi0 = rng.uniform(-math.pi, math.pi, L)
    psin = rng.uniform(-math.pi, math.pi, nf)
    st_ = {
        "r0": rng.normal(0, 20, (L, 2)), "v0": rng.normal(0, 1, (L, 2)),
        "f0": rng.normal(0, 1, (L, 2)), "psi0": psi0,
        "s0": np.c_[np.cos(psi0), np.sin(psi0)], "sn": np.c_[np.cos(psin), np.sin(psin)],
        "rn": rng.normal(0, 20, (nf, 2)), "vn": rng.normal(0, 1, (nf, 2)),
        "theta": rng.uniform(0.0, 0.4, (nf, 4, 2)),
        "k": rng.uniform(1, 50, nf), "c": rng.uniform(1, 30, nf),
        "q_n": rng.uniform(-8, 8, nf), "q_s": rng.uniform(-8, 8, nf),
        "omega0": rng.normal(0, 0.3, L), "omega0_dot": rng.normal(0, 0.3, L),
        "mu_n": rng.uniform(0, 0.4, nf), "mu_0": rng.uniform(0, 0.4, L),
        "beta_n": rng.uniform(0, 0.3, nf), "beta_0": rng.uniform(0, 0.3, L),
    }
    st_["p"] = st_["c"] * rng.uniform(0.01, 0.99, nf)
    return st_


def _closed_loop(s):
    """e, e_dot, e_ddot, the Eq. 52 right-hand side and theta_dot for a random state, with the
    follower law applied to the exact point-mass dynamics r_dd = f - (mu s + beta v) g."""
    g = G
    q, q_d, q_dd = rigid_q(s["q_n"], s["q_s"], s["psi0"], s["omega0"], s["omega0_dot"])
    e, e_dot = tracking_errors(s["r0"], s["v0"], s["rn"], s["vn"], q, q_d)
    f_n = follower_adaptive(s["f0"], s["s0"], s["v0"], s["sn"], s["vn"], e, e_dot, q_dd,
                            s["theta"], s["k"], s["c"], g)
    mu0, b0 = s["mu_0"][:, None], s["beta_0"][:, None]
    a0 = s["f0"] - (mu0 * s["s0"] + b0 * s["v0"]) * g  # Eq. 18, leader
    an = f_n - (s["mu_n"][:, None] * s["sn"] + s["beta_n"][:, None] * s["vn"]) * g  # follower
    e_dd = a0 - an + q_dd  # Eq. 34
    th = s["theta"]
    nf = e.shape[0]
    mt_n = s["mu_n"][:, None] - th[:, 0]  # M_tilde_n diagonal (Eq. 41)
    mt_0 = np.broadcast_to(s["mu_0"][:, None], (nf, 2)) - th[:, 1]  # (Eq. 42)
    bt_n = s["beta_n"][:, None] - th[:, 2]  # (Eq. 43)
    bt_0 = np.broadcast_to(s["beta_0"][:, None], (nf, 2)) - th[:, 3]  # (Eq. 44)
    rhs = (mt_n * s["sn"] - mt_0 * s["s0"] + bt_n * s["vn"] - bt_0 * s["v0"]) * g  # Eq. 52
    rates = estimator_rates(e, e_dot, s["p"], s["s0"], s["v0"], s["sn"], s["vn"])
    return e, e_dot, e_dd, rhs, rates


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("shared", [True, False])
def test_eq52_closed_loop_identity(seed, shared):
    s = _random_state(np.random.default_rng(seed), 4, shared)
    e, e_dot, e_dd, rhs, _ = _closed_loop(s)
    lhs = e_dd + s["c"][:, None] * e_dot + s["k"][:, None] * e
    # a pure algebraic identity: only rounding of sums of terms of size <= ~1e3 remains
    scale = 1.0 + np.abs(s["k"][:, None] * e).max() + np.abs(s["c"][:, None] * e_dot).max()
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=64 * EPS * scale)
    assert np.abs(lhs - rhs).max() < 1e-12 * scale


@pytest.mark.parametrize("seed", range(20))
def test_eq59_is_the_time_derivative_of_v(seed):
    s = _random_state(np.random.default_rng(100 + seed), 3)
    e, e_dot, e_dd, _, rates = _closed_loop(s)

    def v_at(de=0.0, dd=0.0, dth=0.0):
        return lyapunov(e + de, e_dot + dd, s["theta"] + dth, s["mu_n"], s["mu_0"], s["beta_n"],
                        s["beta_0"], s["k"], s["c"], s["p"], G)[0]

    # V is quadratic in (e, e_dot, theta), so the central difference along the closed-loop
    # direction (e_dot, e_ddot, theta_dot) is exact but for round-off (~eps |V| / h)
    h = 1e-3
    vp, vm = v_at(h * e_dot, h * e_dd, h * rates), v_at(-h * e_dot, -h * e_dd, -h * rates)
    chain = (vp - vm) / (2 * h)
    v_dot = lyapunov(e, e_dot, s["theta"], s["mu_n"], s["mu_0"], s["beta_n"], s["beta_0"],
                     s["k"], s["c"], s["p"], G)[1]
    assert np.all(np.abs(chain - v_dot) <= 64 * EPS * (np.abs(vp) + np.abs(vm)) / h)
    assert np.all(v_dot <= 0.0)
    # the same without the estimator (theta_dot = 0) is NOT Eq. 59: the cross term
    # sigma . (Eq. 52 rhs) remains - the estimators are what cancel it
    frozen = (v_at(h * e_dot, h * e_dd) - v_at(-h * e_dot, -h * e_dd)) / (2 * h)
    assert np.abs(frozen - v_dot).max() > 1e-6


def test_lyapunov_value_eq54():
    rng = np.random.default_rng(7)
    s = _random_state(rng, 3)
    e, e_dot = rng.normal(0, 0.1, (3, 2)), rng.normal(0, 0.1, (3, 2))
    v, _ = lyapunov(e, e_dot, s["theta"], s["mu_n"], s["mu_0"], s["beta_n"], s["beta_0"],
                    s["k"], s["c"], s["p"], G)
    for f in range(3):
        gam = np.array([[s["k"][f] + s["p"][f] * s["c"][f], s["p"][f]], [s["p"][f], 1.0]])
        quad = sum(0.5 * np.array([e[f, j], e_dot[f, j]]) @ gam @ np.array([e[f, j], e_dot[f, j]])
                   for j in range(2))
        truth = np.array([s["mu_n"][f], s["mu_0"][0], s["beta_n"][f], s["beta_0"][0]])[:, None]
        est = 0.5 * G * ((truth - s["theta"][f]) ** 2).sum()
        assert v[f] == pytest.approx(quad + est, rel=1e-13)


def test_estimator_rates_eqs_45_48():
    rng = np.random.default_rng(3)
    s = _random_state(rng, 3)
    e, e_dot = rng.normal(0, 0.1, (3, 2)), rng.normal(0, 0.1, (3, 2))
    rates = estimator_rates(e, e_dot, s["p"], s["s0"], s["v0"], s["sn"], s["vn"])
    sig = e_dot + s["p"][:, None] * e
    np.testing.assert_array_equal(rates[:, 0], sig * s["sn"])  # Eq. 45
    np.testing.assert_array_equal(rates[:, 1], -sig * s["s0"])  # Eq. 46
    np.testing.assert_array_equal(rates[:, 2], sig * s["vn"])  # Eq. 47
    np.testing.assert_array_equal(rates[:, 3], -sig * s["v0"])  # Eq. 48


def test_estimators_euler_step_and_freeze():
    rng = np.random.default_rng(4)
    theta = rng.uniform(0, 0.3, (4, 4, 2))
    rates = rng.normal(0, 1, (4, 4, 2))
    frozen = np.array([False, True, False, True])
    out = estimators(theta, rates, frozen, DT)
    assert np.array_equal(out[frozen], theta[frozen])  # bit-identical while halted
    assert np.array_equal(out[~frozen], theta[~frozen] + rates[~frozen] * DT)
    assert out is not theta and np.array_equal(theta, theta.copy())


def test_tracking_errors_and_formation_error():
    rng = np.random.default_rng(5)
    s = _random_state(rng, 5)
    q, q_d = rng.normal(0, 3, (5, 2)), rng.normal(0, 1, (5, 2))
    e, e_dot = tracking_errors(s["r0"], s["v0"], s["rn"], s["vn"], q, q_d)
    np.testing.assert_array_equal(e, s["r0"] - s["rn"] + q)  # Eq. 32
    np.testing.assert_array_equal(e_dot, s["v0"] - s["vn"] + q_d)  # Eq. 33
    fleet_of = np.array([0, 1, 0, 1, 1])
    size = np.array([2.5, 4.0])
    fe = formation_error(e, fleet_of, size)
    norms = np.hypot(e[:, 0], e[:, 1])
    np.testing.assert_allclose(fe, [norms[[0, 2]].sum() / 2.5, norms[[1, 3, 4]].sum() / 4.0],
                               rtol=1e-15)  # Eqs. 36-37


@pytest.mark.parametrize("seed", range(5))
def test_vectorised_laws_equal_per_follower_calls(seed):
    s = _random_state(np.random.default_rng(200 + seed), 6, shared_leader=False)
    g = G
    q, q_d, q_dd = rigid_q(s["q_n"], s["q_s"], s["psi0"], s["omega0"], s["omega0_dot"])
    e, e_dot = tracking_errors(s["r0"], s["v0"], s["rn"], s["vn"], q, q_d)
    f_all = follower_adaptive(s["f0"], s["s0"], s["v0"], s["sn"], s["vn"], e, e_dot, q_dd,
                              s["theta"], s["k"], s["c"], g)
    r_all = estimator_rates(e, e_dot, s["p"], s["s0"], s["v0"], s["sn"], s["vn"])
    v_all, vd_all = lyapunov(e, e_dot, s["theta"], s["mu_n"], s["mu_0"], s["beta_n"], s["beta_0"],
                             s["k"], s["c"], s["p"], g)
    for f in range(6):
        one = slice(f, f + 1)
        qf, qdf, qddf = rigid_q(s["q_n"][one], s["q_s"][one], s["psi0"][one], s["omega0"][one],
                                s["omega0_dot"][one])
        assert np.array_equal(qf, q[one]) and np.array_equal(qdf, q_d[one])
        assert np.array_equal(qddf, q_dd[one])
        ef, edf = tracking_errors(s["r0"][one], s["v0"][one], s["rn"][one], s["vn"][one], qf, qdf)
        assert np.array_equal(ef, e[one]) and np.array_equal(edf, e_dot[one])
        ff = follower_adaptive(s["f0"][one], s["s0"][one], s["v0"][one], s["sn"][one],
                               s["vn"][one], ef, edf, qddf, s["theta"][one], s["k"][one],
                               s["c"][one], g)
        assert np.array_equal(ff, f_all[one])
        rf = estimator_rates(ef, edf, s["p"][one], s["s0"][one], s["v0"][one], s["sn"][one],
                             s["vn"][one])
        assert np.array_equal(rf, r_all[one])
        vf, vdf = lyapunov(ef, edf, s["theta"][one], s["mu_n"][one], s["mu_0"][one],
                           s["beta_n"][one], s["beta_0"][one], s["k"][one], s["c"][one],
                           s["p"][one], g)
        assert np.array_equal(vf, v_all[one]) and np.array_equal(vdf, vd_all[one])
    # a (1, ...) leader broadcasts like the same leader repeated per follower
    sh = _random_state(np.random.default_rng(300 + seed), 6, shared_leader=True)
    rep = {key: (np.repeat(val, 6, axis=0) if key in ("r0", "v0", "f0", "s0", "psi0", "omega0",
                                                      "omega0_dot", "mu_0", "beta_0") else val)
           for key, val in sh.items()}
    for st_ in (sh, rep):
        st_["q"] = rigid_q(st_["q_n"], st_["q_s"], st_["psi0"], st_["omega0"], st_["omega0_dot"])
        st_["ee"] = tracking_errors(st_["r0"], st_["v0"], st_["rn"], st_["vn"], st_["q"][0], st_["q"][1])
        st_["f"] = follower_adaptive(st_["f0"], st_["s0"], st_["v0"], st_["sn"], st_["vn"], *st_["ee"],
                                     st_["q"][2], st_["theta"], st_["k"], st_["c"], g)
        st_["V"] = lyapunov(*st_["ee"], st_["theta"], st_["mu_n"], st_["mu_0"], st_["beta_n"],
                            st_["beta_0"], st_["k"], st_["c"], st_["p"], g)
    for key in ("q", "ee", "V"):
        for a, b in zip(sh[key], rep[key], strict=True):
            assert np.array_equal(a, b)
    assert np.array_equal(sh["f"], rep["f"])


# -- leader PI --------------------------------------------------------------------------


def _pi(v0d, psi0d, v0, integral, f_max=2.0, k_p=32.0, k_i=64.0):
    return leader_pi(np.array([v0d]), np.array([psi0d]), np.array([v0], float),
                     np.array([integral], float), np.array([k_p]), np.array([k_i]),
                     np.array([f_max]), DT)


def test_leader_pi_unsaturated_is_eq29():
    psi = 0.7
    v0, integral = [0.5, 0.3], [0.01, -0.02]
    f, i_new, sat = _pi(1.0, psi, v0, integral, f_max=100.0)
    err = np.array([math.cos(psi), math.sin(psi)]) - np.array(v0)  # v_0d s_0d - v_0 (Eqs. 26-27)
    np.testing.assert_allclose(i_new[0], np.array(integral) + err * DT, rtol=1e-15)
    np.testing.assert_allclose(f[0], 32.0 * err + 64.0 * i_new[0], rtol=1e-14)
    assert not sat[0]


def test_leader_pi_holds_the_integral_while_saturated_and_winding():
    # a large error along the command: output beyond the disc and err . f > 0 -> hold
    integral = [0.02, 0.0]
    f, i_new, sat = _pi(3.0, 0.0, [0.0, 0.0], integral, f_max=2.0)
    assert sat[0]
    assert np.array_equal(i_new[0], integral)  # conditional integration
    np.testing.assert_allclose(f[0], 32.0 * np.array([3.0, 0.0]) + 64.0 * np.array(integral),
                               rtol=1e-15)


def test_leader_pi_integrates_when_saturated_but_unwinding():
    # a wound-up integral pushes out of the disc against the error: err . f < 0 -> integrate
    integral = [1.0, 0.0]
    f, i_new, sat = _pi(0.9, 0.0, [1.0, 0.0], integral, f_max=2.0)
    err = np.array([-0.1, 0.0])
    assert sat[0] and (f[0] @ err) < 0
    np.testing.assert_allclose(i_new[0], np.array(integral) + err * DT, rtol=1e-15)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 3), st.floats(-3.2, 3.2), st.floats(-2, 2), st.floats(-2, 2),
                          st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)), min_size=1, max_size=6))
def test_leader_pi_rows_are_independent(rows):
    a = np.array(rows)
    n = len(rows)
    args = (a[:, 0], a[:, 1], a[:, 2:4].copy(), a[:, 4:6].copy(), np.full(n, 32.0),
            np.full(n, 64.0), np.full(n, 2.0), DT)
    f, i_new, sat = leader_pi(*args)
    for i in range(n):
        fi, ii, si = leader_pi(a[i:i + 1, 0], a[i:i + 1, 1], a[i:i + 1, 2:4].copy(),
                               a[i:i + 1, 4:6].copy(), np.full(1, 32.0), np.full(1, 64.0),
                               np.full(1, 2.0), DT)
        assert np.array_equal(fi[0], f[i]) and np.array_equal(ii[0], i_new[i]) and si[0] == sat[i]
