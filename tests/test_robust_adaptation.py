"""Robust modifications of the followers' estimators (docs/robust-adaptation.md).

Projection keeps Theorem 1 (V non-increasing between terrain changes) with bounds that
contain the truth; sigma-modification turns it into ultimate boundedness, V_dot <= -alpha V
+ beta, whose comparison solution bounds V; the dead zone holds the estimates while the
tracking error is inside it. The paper's law ("none") is the default and unchanged
(tests/test_one_loop.py holds the loop to the oracle, bit for bit).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from control_helpers import DT, PAPER_LEADER, G, lyapunov_step_bound
from test_control import Q_LINE, THEOREM_T, _kcp, theorem_scenario

from rover_mj.errors import InputError
from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation


def with_adaptation(sc, **follower):
    rovers = (sc.rovers[0],) + tuple(dataclasses.replace(r, **follower) for r in sc.rovers[1:])
    return dataclasses.replace(sc, rovers=rovers)


def truth(r) -> np.ndarray:
    """(T, F, 4, 2) the true coefficients each estimate stands for (Eqs. 41-44)."""
    nf = r.theta.shape[1]
    mu0 = np.repeat(r.mu[:, :1], nf, axis=1)
    b0 = np.repeat(r.beta_s_per_m[:, :1], nf, axis=1)
    t = np.stack([r.mu[:, 1:], mu0, r.beta_s_per_m[:, 1:], b0], axis=2)
    return np.repeat(t[..., None], 2, axis=3)


@pytest.fixture(scope="module")
def projection_runs():
    """The Theorem 1 scenario (tests/test_control.py) with the estimates starting at 0, so
    that Eqs. 45-48 drive some of them negative: the paper's law and projection onto
    [0, 0.3] (which contains every true value: 0.1-0.2 and 0.07-0.14)."""
    sc, tm, followers = theorem_scenario(None)
    out = {}
    for mode in ("none", "projection"):
        s = with_adaptation(sc, mu_hat0=0.0, beta_hat0_s_per_m=0.0, adaptation=mode,
                            mu_hat_max=0.3, beta_hat_max_s_per_m=0.3)
        out[mode] = Simulation(s, terrain=tm).run(THEOREM_T)
    return out, _kcp(followers)


def test_projection_keeps_the_estimates_in_their_bounds_and_theorem1(projection_runs):
    runs, (k, c, p) = projection_runs
    none, proj = runs["none"], runs["projection"]
    assert not proj.saturated[:, 1:].any()  # Theorem 1's precondition
    assert none.theta.min() < -0.04  # the paper's law goes negative here ...
    assert proj.theta.min() == 0.0 and proj.theta.max() <= 0.3  # ... projection does not
    assert (proj.theta[1000:] == 0.0).sum() > 10000  # and the bound is active
    # V never rises beyond the discretisation between terrain changes (the same bound as the
    # paper's law: clipping onto a box that contains the truth only shortens theta_tilde)
    dV, bound, valid = lyapunov_step_bound(proj, k, c, p, Q_LINE, np.zeros(2),
                                           PAPER_LEADER["mass_kg"])
    assert not (valid[:, None] & (dV > bound)).any()
    # and it ends no higher than the paper's law's (the same disturbances, shorter errors)
    assert np.all(proj.lyapunov[-1] <= none.lyapunov[-1])


@pytest.fixture(scope="module", params=[0.05, 0.5])
def sigma_run(request):
    """One disturbance: the leader drives onto a difficult patch at ~2.5 s and stays on it
    (mu_0, beta_0: 0.1, 0.07 -> 0.2, 0.14), 60 s; estimates start at the easy truth."""
    sigma = request.param
    sc, tm, followers = theorem_scenario(None, duration_s=60.0, turns=False,
                                         follower_patch=False)
    s = with_adaptation(sc, adaptation="sigma", sigma_s1=sigma)
    return sigma, Simulation(s, terrain=tm).run(60.0), _kcp(followers)


def test_sigma_modification_is_ultimately_bounded(sigma_run):
    """V_dot <= -(c - p)|e_dot|^2 - k p |e|^2 - (g sigma / 2)|theta_tilde|^2 + (g sigma / 2)
    |theta* - theta_0|^2 <= -alpha V + beta, alpha = min(2 min(c - p, k p) / lambda_max(Gamma),
    sigma), beta = (g sigma / 2)|theta* - theta_0|^2 (docs/robust-adaptation.md). After the
    terrain change at t_c: V(t) <= beta / alpha + (V(t_c) - beta / alpha) exp(-alpha (t - t_c))."""
    sigma, r, (k, c, p) = sigma_run
    assert not r.saturated[:, 1:].any()
    zc = np.flatnonzero(np.any(np.diff(r.zone, axis=0) != 0, axis=1))
    assert zc.size == 1  # the one change
    i0 = zc[0] + 1
    th_star = truth(r)[i0]  # (F, 4, 2) constant from here on
    theta0 = r.theta[0]
    # each step's discretisation beyond dt V_dot (the O(dt^2) terms of tests/test_control.py's
    # Theorem 1 bound: V may rise by them on a step, e.g. the first after the change)
    _, step, _ = lyapunov_step_bound(r, k, c, p, Q_LINE, np.zeros(2), PAPER_LEADER["mass_kg"])
    slack = np.maximum(step - DT * r.lyapunov_rate[:-1], 0.0)
    for f in range(r.theta.shape[1]):
        gamma = np.array([[k[f] + p[f] * c[f], p[f]], [p[f], 1.0]])
        alpha = min(2 * min(c[f] - p[f], k[f] * p[f]) / np.linalg.eigvalsh(gamma).max(), sigma)
        beta = 0.5 * G * sigma * ((th_star[f] - theta0[f]) ** 2).sum()
        v = r.lyapunov[i0:, f]
        # the comparison system w_{i+1} = w_i + dt (beta - alpha w_i) + slack_i, w_0 = V(t_c):
        # V_i <= w_i by induction (1 - alpha dt > 0); w -> beta / alpha, the ultimate bound
        w = np.empty_like(v)
        w[0] = v[0]
        for i in range(1, v.size):
            w[i] = w[i - 1] + DT * (beta - alpha * w[i - 1]) + slack[i0 + i - 1, f]
        assert np.all(v <= w + 1e-12), f
        assert w[-1] < 1.05 * beta / alpha  # and the bound has settled near beta / alpha
        # the estimates stay within sup|tau| / sigma of theta_0 (a stable first-order filter)
    e, ed = r.e_m, r.e_dot_m_s
    s_n = np.stack([np.cos(r.heading_rad[:, 1:]), np.sin(r.heading_rad[:, 1:])], axis=2)
    s_0 = np.stack([np.cos(r.heading_rad[:, :1]), np.sin(r.heading_rad[:, :1])], axis=2)
    sig = ed + p[None, :, None] * e  # (T, F, 2)
    tau = np.stack([sig * s_n, -sig * s_0, sig * r.v_m_s[:, 1:], -sig * r.v_m_s[:, :1]], axis=2)
    sup = np.maximum.accumulate(np.abs(tau), axis=0)
    assert np.all(np.abs(r.theta - theta0) <= sup / sigma * (1 + 1e-6) + 1e-12)


def test_sigma_keeps_estimates_nearer_their_anchor_than_the_paper_law(sigma_run):
    sigma, r, _ = sigma_run
    sc, tm, _ = theorem_scenario(None, duration_s=60.0, turns=False, follower_patch=False)
    paper = Simulation(sc, terrain=tm).run(60.0)
    gap = np.abs(r.theta[-1] - r.theta[0]).max()
    assert gap < np.abs(paper.theta[-1] - paper.theta[0]).max()


def test_dead_zone_holds_the_estimates_inside_it():
    """Inside the dead zone (|e_n| <= e_0) a step leaves the estimates bit-identical; outside
    it they move as Eqs. 45-48 say."""
    sc, tm, _ = theorem_scenario(None)
    e0 = 0.01
    r = Simulation(with_adaptation(sc, adaptation="dead_zone", dead_zone_m=e0),
                   terrain=tm).run(THEOREM_T)
    inside = np.hypot(r.e_m[:-1, :, 0], r.e_m[:-1, :, 1]) <= e0  # the error step i used
    moved = np.any(r.theta[1:] != r.theta[:-1], axis=(2, 3))
    assert inside.any() and (~inside).any()
    assert not moved[inside].any()
    assert moved[~inside & r.estimating[:-1]].all()


@pytest.mark.parametrize(("follower", "key", "words"), [
    ({"adaptation": "sigma", "sigma_s1": -0.1}, "rovers[1].sigma_s1", "must be > 0"),
    ({"adaptation": "sigma", "sigma_s1": 0.0}, "rovers[1].sigma_s1", "must be > 0"),
    ({"sigma_s1": -1.0}, "rovers[1].sigma_s1", "must be >= 0"),
    ({"adaptation": "projection", "mu_hat_max": 0.05}, "rovers[1].mu_hat_max",
     "exclude the initial estimate 0.1"),
    ({"adaptation": "projection", "beta_hat_max_s_per_m": 0.01},
     "rovers[1].beta_hat_max_s_per_m", "exclude the initial estimate 0.07"),
    ({"adaptation": "dead_zone", "dead_zone_m": 0.0}, "rovers[1].dead_zone_m", "must be > 0"),
    ({"adaptation": "leakage"}, "rovers[1].adaptation", "leakage"),
    ({"adaptation": "sigma", "sigma_s1": 1000.0}, "rovers[1].sigma_s1", "must be below 1"),
])
def test_bad_robust_parameters_are_refused(follower, key, words):
    d = {"rovers": [{"name": "leader"}, {"name": "f1", "start_xy_m": [2.5, 0.0], **follower}]}
    with pytest.raises(InputError) as info:
        scenario_from_dict(d, source="s.toml")
    assert info.value.key == key and words in str(info.value), str(info.value)


def test_the_leader_has_no_adaptation():
    with pytest.raises(InputError, match="leader does not estimate"):
        scenario_from_dict({"rovers": [{"name": "leader", "adaptation": "sigma"}]})


# -- drift under velocity noise (errors in variables: docs/robust-adaptation.md, "Drift") ---
def noisy_pair(duration_s: float, **follower):
    """A leader and a follower 2.5 m to its right on a straight at 1 m/s, the follower's
    velocity sensed with 1 cm/s white noise: the paper's beta_hat_n,y drifts at -1e-4 /s."""
    f = {"name": "f1", "start_xy_m": [0.0, -2.5], "start_heading_deg": 0.0,
         "sensing": {"velocity_noise_std_m_s": 0.01}, **follower}
    sc = scenario_from_dict({"rovers": [{"name": "leader", "start_heading_deg": 0.0}, f],
                             "phases": [{"kind": "straight", "speed_m_s": 1.0,
                                         "duration_s": duration_s}]})
    return Simulation(sc).run(log_every=10)


def test_sigma_holds_the_drift_at_sigma_v2_over_sigma():
    """theta_hat_dot = tau - sigma (theta_hat - theta_0) with E[tau] = -sigma_v^2: the
    estimate settles at theta_0 - sigma_v^2 / sigma (time constant 1 / sigma = 20 s): -2e-3
    for sigma_v = 1 cm/s, sigma = 0.05 /s. Its fluctuation about that is 0.4 % (std,
    measured); the 40 s mean holds about one time constant's independent value, so its
    standard error is ~0.4 % too: 2 % is five of them (measured: 0.5 % off)."""
    r = noisy_pair(120.0, adaptation="sigma", sigma_s1=0.05)
    late = r.t_s > 80.0
    offset = (r.theta[late, 0, 2, 1] - 0.07).mean()
    assert offset == pytest.approx(-1e-4 / 0.05, rel=0.02)


def test_projection_stops_the_drift_at_its_bound():
    """Started at beta_hat = 0.004 s/m the paper's law drifts below 0 within ~40 s (a
    negative friction coefficient); projection holds it at 0."""
    kw = {"beta_hat0_s_per_m": 0.004}
    paper = noisy_pair(80.0, **kw)
    proj = noisy_pair(80.0, adaptation="projection", **kw)
    assert paper.theta[-1, 0, 2, 1] < -0.002
    assert proj.theta[:, 0, 2, 1].min() == 0.0 and (proj.theta[:, 0] >= 0.0).all()
    assert (proj.theta[-1000:, 0, 2, 1] == 0.0).mean() > 0.5  # held at the bound


def test_dead_zone_stops_the_drift():
    """Started 0.5 m off its slot, the follower learns while |e_n| > 2 cm; once inside the
    dead zone the noise-driven error (< 1 mm) never leaves it, and the estimates do not
    move again: no drift."""
    r = noisy_pair(60.0, adaptation="dead_zone", dead_zone_m=0.02, start_xy_m=[0.0, -3.0])
    err = np.hypot(r.e_m[:, 0, 0], r.e_m[:, 0, 1])
    inside = np.flatnonzero(err <= 0.02)
    first = inside[0]
    assert np.all(err[first:] <= 0.02)  # it stays inside
    assert np.any(r.theta[first] != r.theta[0])  # it learnt on the way in
    assert (r.theta[first + 1:] == r.theta[first + 1]).all()


def test_a_projection_box_that_excludes_the_terrain_warns():
    import warnings

    from rover_mj.errors import InputWarning
    from rover_mj.paths import experiments_dir
    from rover_mj.scenario import load_scenario

    path = experiments_dir() / "paper_mission" / "scenario.toml"
    for mu_max, warned in ((0.2, True), (0.5, False)):
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")
            load_scenario(path, {"rovers[1]": {"adaptation": "projection", "mu_hat_max": mu_max}})
        texts = [str(w.message) for w in got if issubclass(w.category, InputWarning)]
        assert bool([t for t in texts if "excludes zone" in t]) == warned, texts


#: the follower's gains (the defaults): k_n (1/s^2), c_n (1/s); c^2 >= 4 k, so the error
#: dynamics e_dd + c e_d + k e = u are overdamped: h(t) >= 0 and ||h||_1 = 1 / k
K_N, C_N = 16.0, 16.0


def noise_error_bound_m(r, rows: np.ndarray, sigma_v: float, mu: float = 0.1,
                        beta: float = 0.07) -> float:
    """The bound on |e_n| of docs/robust-adaptation.md, "Error bound under noise", for the
    logged ``rows`` of the run ``r`` of a follower whose velocity is sensed with white noise
    sigma_v (m/s), on uniform ground (mu, beta): per axis j,

        |e_j| <= sup |u_j| / k + 5 sigma_v (c + g (beta_hat_max + mu_hat_max / v_min)) sqrt(dt / (2 c k)),

    u_j = g [(mu - mu_hat_n) s_nj + (mu_hat_0n - mu) s_0j + (beta - beta_hat_n) v_nj
    + (beta_hat_0n - beta) v_0j] on the true motion (the estimates' error), the second term
    five standard deviations of the error the noise drives through c_n e_dot and the
    friction terms (variance q / (2 c k) for white noise of intensity q = (c sigma_v)^2 dt).
    The two axes combine in quadrature for |e_n|."""
    def unit(v):
        return v / np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-12)[:, None]

    v0, vn = r.v_m_s[rows, 0], r.v_m_s[rows, 1]
    th = r.theta[rows, 0]
    u = G * ((mu - th[:, 0]) * unit(vn) + (th[:, 1] - mu) * unit(v0)
             + (beta - th[:, 2]) * vn + (th[:, 3] - beta) * v0)
    speed = np.hypot(vn[:, 0], vn[:, 1])
    gain = C_N + G * (th[:, 2].max() + th[:, 0].max() / speed.min())
    noise = 5.0 * sigma_v * gain * np.sqrt(DT / (2.0 * C_N * K_N))
    per_axis = np.abs(u).max(axis=0) / K_N + noise
    return float(np.hypot(*per_axis))


@pytest.mark.parametrize("mode", [{"adaptation": "projection", "mu_hat_max": 0.5,
                                   "beta_hat_max_s_per_m": 0.5, "beta_hat0_s_per_m": 0.03},
                                  {"adaptation": "sigma", "sigma_s1": 0.05}],
                         ids=["projection", "sigma"])
def test_under_noise_the_error_stays_inside_its_derived_bound(mode):
    """600 s under 1 cm/s of velocity noise (the drift conditions): the estimates stay in
    their documented bounds, and the tracking error |e_n| inside noise_error_bound_m at
    every logged step after the start (20 s).
    - Projection starts beta_hat at 0.03 s/m, so the drift (-1e-4 /s) reaches the bound 0
      at ~300 s and the box [0, 0.5] is active for half the run.
    - Sigma: every estimate within sigma_v^2 / sigma = 2e-3 of its prior, + 10 % for the
      leak's own fluctuation (5 of its standard deviations, sigma_v^2 sqrt(dt / sigma) =
      1.4e-5, are 3.5 %; measured 2.05e-3).
    Measured |e_n| max 0.89 mm against bounds of 1.8 mm, which the noise term dominates.
    The a priori bound with the whole projection box as the estimates' error is 0.38 m
    (docs/robust-adaptation.md)."""
    r = noisy_pair(600.0, **mode)
    th = r.theta[:, 0]
    if mode["adaptation"] == "projection":
        assert th.min() >= 0.0 and th[:, (0, 1)].max() <= 0.5 and th[:, (2, 3)].max() <= 0.5
        assert (th[:, 2, 1] == 0.0).mean() > 0.3  # held at its bound
    else:
        prior = np.array([0.1, 0.1, 0.07, 0.07])[None, :, None]
        assert np.abs(th - prior).max() <= 1.1 * 1e-4 / 0.05
    assert not r.saturated[:, 1].any()  # (the bound is the unsaturated loop's)
    late = r.t_s > 20.0
    err = np.hypot(r.e_m[late, 0, 0], r.e_m[late, 0, 1])
    bound = noise_error_bound_m(r, late, 0.01)
    assert err.max() <= bound, (err.max(), bound)
    assert bound < 0.005  # and it is a useful bound: 0.2 % of the formation's size
