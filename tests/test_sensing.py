"""Sensing models (docs/sensing.md): the laws see the truth plus biases and noise, the plant
keeps the truth, both are logged, every draw comes from the scenario's seed.

Closed forms: the noise's sample std, the biases' means, a random walk's variance growing
as sigma_w^2 t, the zero-order hold between samples; and the errors-in-variables drift of
the paper's estimators under velocity noise (docs/robust-adaptation.md, "Drift").
"""

from __future__ import annotations

import numpy as np
import pytest

from rover_mj.batch import BatchSimulation
from rover_mj.errors import InputError
from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation


def two(sensing: dict | None = None, leader_sensing: dict | None = None, seed: int = 0,
        duration_s: float = 20.0, **follower) -> dict:
    """A leader and one follower 2.5 m to its right on a straight at 1 m/s (easy ground)."""
    f = {"name": "f1", "start_xy_m": [0.0, -2.5], "start_heading_deg": 0.0, **follower}
    lead = {"name": "leader", "start_heading_deg": 0.0}
    if sensing is not None:
        f["sensing"] = sensing
    if leader_sensing is not None:
        lead["sensing"] = leader_sensing
    return {"seed": seed, "rovers": [lead, f],
            "phases": [{"kind": "straight", "speed_m_s": 1.0, "duration_s": duration_s}]}


def run(d: dict, **kw):
    return Simulation(scenario_from_dict(d)).run(**kw)


def test_noise_and_biases_have_their_closed_form_statistics():
    """100 000 samples: the sensed-minus-true mean is the bias within 4 standard errors
    (sigma / sqrt(n)), the std is sigma within 4 standard errors of a std (sigma / sqrt(2 n));
    the leader's own model is independent of the follower's."""
    s = {"position_noise_std_m": 0.01, "velocity_noise_std_m_s": 0.02,
         "position_bias_m": [0.05, -0.03], "velocity_bias_m_s": [0.004, 0.0]}
    r = run(two(s, leader_sensing={"position_noise_std_m": 0.02}, duration_s=100.0))
    n = r.t_s.size
    dp = r.xy_sensed_m[:, 1] - r.xy_m[:, 1]
    dv = r.v_sensed_m_s[:, 1] - r.v_m_s[:, 1]
    for d, sigma, bias in ((dp, 0.01, (0.05, -0.03)), (dv, 0.02, (0.004, 0.0))):
        assert np.allclose(d.mean(axis=0), bias, atol=4 * sigma / np.sqrt(n))
        assert np.allclose(d.std(axis=0), sigma, rtol=4 / np.sqrt(2 * n))
    dl = r.xy_sensed_m[:, 0] - r.xy_m[:, 0]
    assert np.allclose(dl.std(axis=0), 0.02, rtol=4 / np.sqrt(2 * n))
    assert abs(np.corrcoef(dl[:, 0], dp[:, 0])[0, 1]) < 4 / np.sqrt(n)
    assert np.array_equal(r.v_sensed_m_s[:, 0], r.v_m_s[:, 0])  # no velocity model: the truth


def test_a_sample_rate_holds_each_sample():
    """At 20 Hz (every 50 steps of 1 ms) the sensed position changes only on sample steps,
    and there it is the truth of that step plus the noise."""
    r = run(two({"position_noise_std_m": 0.01, "rate_hz": 20.0}, duration_s=2.0))
    xs = r.xy_sensed_m[:, 1]
    changed = np.flatnonzero(np.any(xs[1:] != xs[:-1], axis=1)) + 1
    assert np.array_equal(changed, np.arange(50, r.t_s.size, 50))
    between = np.setdiff1d(np.arange(r.t_s.size), changed)
    assert np.array_equal(xs[between[1:]], xs[between[1:] - 1])  # held
    # 2 x 39 samples: the std of a std is sigma / sqrt(2 x 78) = 8 %; 4 of them: 32 %
    assert (xs[changed] - r.xy_m[changed, 1]).std() == pytest.approx(0.01, rel=0.32)


def test_a_sample_rate_alone_is_a_noise_free_hold():
    """rate_hz with no noise, bias or walk: the sensed position is the truth of each sample
    step (every 100 steps at 10 Hz), held in between (it was once taken for no model)."""
    r = run(two({"rate_hz": 10.0}, duration_s=1.0))
    xs, xy = r.xy_sensed_m[:, 1], r.xy_m[:, 1]
    changed = np.flatnonzero(np.any(xs[1:] != xs[:-1], axis=1)) + 1
    assert np.array_equal(changed, np.arange(100, r.t_s.size, 100))
    assert np.array_equal(xs[changed], xy[changed])  # the truth at the sample, no noise
    assert np.array_equal(xs[99], xs[0]) and not np.array_equal(xy[99], xy[0])  # held


@pytest.mark.slow
@pytest.mark.parametrize("rate_hz", [0.0, 50.0])
def test_a_random_walk_bias_grows_as_sigma_squared_t(rate_hz):
    """200 independent followers (seeds) with a position random walk of 0.01 m/sqrt(s),
    sampled every step or at 50 Hz: across them, the sensed-minus-true variance after n
    samples of period T_s is sigma_w^2 n T_s, within the sampling error of a variance
    (sqrt(2 / 200) = 10 %, 3 sigma: 30 %)."""
    jobs = [(scenario_from_dict(two({"position_walk_m_per_sqrt_s": 0.01, "rate_hz": rate_hz},
                                    seed=s, duration_s=10.0)), None) for s in range(200)]
    res = BatchSimulation(jobs).run(10.0, log_every=100)
    d = np.stack([r.xy_sensed_m[:, 1] - r.xy_m[:, 1] for r in res])  # (200, T, 2)
    period = 1 if rate_hz == 0 else 20  # steps between samples
    for i in (20, 50, 99):
        step = 100 * i  # the logged row's step
        samples = step // period + 1  # samples taken by then (the first at step 0)
        var = d[:, i].var(axis=0)  # per axis; the noise std is 0, only the walk
        assert np.allclose(var, 1e-4 * samples * period * 0.001, rtol=0.3), (step, var)


def test_sensed_runs_are_bit_identical_alone_again_and_in_a_batch():
    s = {"position_noise_std_m": 0.01, "velocity_noise_std_m_s": 0.01,
         "velocity_walk_m_s_per_sqrt_s": 0.001, "rate_hz": 100.0}
    d = two(s, leader_sensing={"position_noise_std_m": 0.005}, seed=7, duration_s=10.0)
    a, b = run(d), run(d)
    other = scenario_from_dict(two(None, seed=3, duration_s=10.0))
    batch = BatchSimulation([(other, None), (scenario_from_dict(d), None)]).run()
    for name in ("xy_m", "xy_sensed_m", "v_sensed_m_s", "theta", "formation_error"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert np.array_equal(getattr(a, name), getattr(batch[1], name)), name
    alone = run(two(None, seed=3, duration_s=10.0))
    assert np.array_equal(alone.theta, batch[0].theta)  # a fleet without sensing: untouched
    assert not np.array_equal(a.theta, run(d | {"seed": 8}).theta)  # another seed, other draws


def test_the_laws_use_what_is_sensed_and_eq36_the_truth():
    """A constant 10 cm position bias on the follower: the follower's law drives its *sensed*
    error to 0, so its true position sits 10 cm off its slot, and the logged formation error
    (Eq. 36 on the truth) is 0.10 / 2.5 = 4 %, while the perceived error is ~0."""
    r = run(two({"position_bias_m": [0.0, 0.1]}, duration_s=30.0))
    assert np.hypot(*r.e_m[-1, 0]) < 1e-4  # the law's error: sensed
    assert r.formation_error[-1] == pytest.approx(0.04, rel=1e-3)
    assert r.formation_error_perceived[-1] < 1e-4


def test_leader_velocity_noise_is_differentiated_into_omega_0_dot():
    """A known limit (docs/sensing.md): the leader senses omega_0 from its PI force over its
    speed and differentiates it for omega_0_dot (Eq. 25's slot accelerations). Velocity noise
    of sigma on the leader puts ~k_P sigma / v of noise on omega_0, and sqrt(2) k_P sigma /
    (v dt) on its derivative: 5 mm/s gives over 200 rad/s^2, and the followers saturate.
    Position noise does not enter the PI. (Factor 2: the speed varies over the run.)"""
    from rover_mj.sensing import SensingWarning

    with pytest.warns(SensingWarning, match="differentiated"):
        noisy = run(two(None, leader_sensing={"velocity_noise_std_m_s": 0.005}, duration_s=10.0))
    quiet = run(two(None, leader_sensing={"position_noise_std_m": 0.005}, duration_s=10.0))
    assert noisy.saturated[:, 1].mean() > 0.9 and quiet.saturated[:, 1].mean() < 0.01
    # white noise through the PI's k_P, over the speed, differenced: sqrt(2) k_P sigma / (v dt)
    # (the fleet slows down under the followers' saturation: v from the run, after 2 s)
    late = noisy.t_s[1:] > 2.0
    v = np.hypot(noisy.v_m_s[1:, 0, 0], noisy.v_m_s[1:, 0, 1])[late]
    w = (np.diff(noisy.omega_0_rad_s) / 0.001)[late]
    expected = np.sqrt(2) * 32 * 0.005 / (np.median(v) * 0.001)
    assert expected / 2 < w.std() < 2 * expected


def test_an_omega_filter_tames_the_leaders_velocity_noise():
    """rovers[0].omega_filter_s = 0.5 s low-passes omega_0 before it is differentiated: with
    5 mm/s of leader velocity noise the formation error stays below 2 % after the start
    (measured 0.96 %) where without it it exceeds 100 % (measured 685 %); the followers
    still saturate part of the time (22 %: the noise also reaches them through v_0 and the
    fed-forward f_0), so the filter is a mitigation, not a state estimator."""
    d = two(None, leader_sensing={"velocity_noise_std_m_s": 0.005}, duration_s=20.0)
    d["rovers"][0]["omega_filter_s"] = 0.5
    r = run(d)
    assert r.formation_error[r.t_s > 3.0].max() < 0.02
    assert r.saturated[:, 1].mean() < 0.5


def test_known_limits_warn_at_load():
    import warnings

    from rover_mj.sensing import SensingWarning

    convoy = two(None, leader_sensing={"position_noise_std_m": 0.01}) | {
        "formation": {"shape": "convoy", "spacing_m": 2.5}}
    for d, words in ((two(None, leader_sensing={"velocity_noise_std_m_s": 0.005}),
                      "differentiated into omega_0_dot"),
                     (convoy, "convoy followers record")):
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")
            scenario_from_dict(d, source="s.toml")
        texts = [str(w.message) for w in got if issubclass(w.category, SensingWarning)]
        assert any(words in t for t in texts), texts
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        scenario_from_dict(two({"velocity_noise_std_m_s": 0.01}), source="s.toml")
    assert not [w for w in got if issubclass(w.category, SensingWarning)]


def test_errors_in_variables_drift_of_the_paper_law():
    """White velocity noise sigma_v on the follower: the viscous estimator's regressor v_nj
    carries the noise that e_dot_nj carries with the opposite sign, so E[tau] gains
    -sigma_v^2 (docs/robust-adaptation.md, "Drift"). Across the track (v_y = 0, nothing to
    push back) beta_hat_n,y then drifts at -sigma_v^2 per second: measured within 5 %
    (sigma_v = 1 cm/s, 110 s; the follower never saturates, so nothing freezes)."""
    sigma = 0.01
    r = run(two({"velocity_noise_std_m_s": sigma}, duration_s=120.0), log_every=10)
    assert not r.saturated[:, 1].any()
    w = r.t_s >= 10.0
    slope = np.polyfit(r.t_s[w], r.theta[w, 0, 2, 1], 1)[0]
    assert slope == pytest.approx(-sigma**2, rel=0.05)


@pytest.mark.parametrize(("key", "value", "words"), [
    ("position_noise_std_m", -0.1, "finite and >= 0"),
    ("velocity_noise_std_m_s", float("nan"), "must be finite"),
    ("rate_hz", 5000.0, "whole number of steps"),
    ("position_bias_m", [0.0, float("inf")], "must be finite"),
    ("position_walk_m_per_sqrt_s", -1.0, "finite and >= 0"),
    ("noise", 0.1, "unknown key"),
    ("rate_hz", 300.0, "whole number of steps"),
    ("rate_hz", 1e-310, "whole number of steps"),
])
def test_bad_sensing_is_refused(key, value, words):
    with pytest.raises(InputError) as info:
        scenario_from_dict(two({key: value}), source="s.toml")
    assert words in str(info.value) and "sensing" in info.value.key, str(info.value)
