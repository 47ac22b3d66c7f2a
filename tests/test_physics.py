"""Plant physics against closed forms: Eq. 68, coast-down, stiction, saturation, zones, obstacles."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from conftest import G, make_plant, one_rover, patch_map
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_mj.terrain import terrain_from_dict

DT = 0.001


def run(plant, force, steps):
    f = np.broadcast_to(np.asarray(force, float), (plant.n, 2)).copy()
    for _ in range(steps):
        plant.step(f)
    return plant.observe()


@pytest.mark.no_loop
@pytest.mark.parametrize("angle_deg", [0.0, 37.0, 90.0])
def test_terminal_speed_on_patch_matches_eq68(angle_deg):
    # m=30 kg, F_max=45 N, mu=0.3, beta=0.28, g=3.7: v_bar = 0.3764 m/s (Eq. 68).
    m, fmax, mu, beta = 30.0, 45.0, 0.3, 0.28
    v_bar = (fmax - mu * m * G) / (beta * m * G)
    assert v_bar == pytest.approx(0.3764, abs=1e-4)
    a = math.radians(angle_deg)
    u = np.array([math.cos(a), math.sin(a)])
    # start 1 m before the border (on easy ground), push at 3 x F_max (saturates to F_max)
    start = -1.0 * u
    tm = terrain_from_dict({
        "default": {"name": "easy", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
        "zones": [{"name": "patch", "kind": "saturating", "mu": mu, "beta_s_per_m": beta,
                   "shape": "rectangle", "center_m": list(500.0 * u), "size_m": [1000.0, 2000.0],
                   "angle_deg": angle_deg}],
    })
    p = make_plant(one_rover(m, fmax, xy=start), tm)
    f = 3 * fmax * u
    on_patch = 0
    while on_patch < int(10.0 / DT):  # 10 s on the patch: 10 speed time constants 1/(beta g)
        obs = run(p, f, 1)
        on_patch += int(obs.zone[0] == 1)
    # after 10 time constants the transient is e^-10.4 = 3e-5 of the initial gap
    assert obs.speed_m_s[0] == pytest.approx(v_bar, rel=5e-3)
    assert obs.speed_m_s[0] == pytest.approx(v_bar, rel=2e-4)  # what we actually reach
    assert np.allclose(obs.v_m_s[0] / obs.speed_m_s[0], u, atol=1e-9)


def coast_closed_form(v0, mu, beta, g):
    """v' = -(mu + beta v) g: stop time and distance."""
    t_stop = math.log(1.0 + beta * v0 / mu) / (beta * g)
    d_stop = (v0 + mu / beta) * (1.0 - math.exp(-beta * g * t_stop)) / (beta * g) - mu / beta * t_stop
    return t_stop, d_stop


@pytest.mark.no_loop
@pytest.mark.parametrize("mu,beta", [(0.1, 0.07), (0.2, 0.14), (0.3, 0.28)])
def test_coast_down_time_distance_and_exact_stop(mu, beta):
    p = make_plant(one_rover(), mu=mu, beta=beta)
    direction = np.array([0.6, 0.8])
    p.data.qvel[:2] = 1.0 * direction
    mujoco.mj_step1(p.model, p.data)
    p._read()
    x0 = p.observe().xy_m[0].copy()
    zero = np.zeros((1, 2))
    steps = 0
    while p.observe().speed_m_s[0] > 0.0:
        p.step(zero)
        steps += 1
        assert steps < 10 / DT
    t_stop, d_stop = coast_closed_form(1.0, mu, beta, G)
    assert steps * DT == pytest.approx(t_stop, rel=0.01)
    dist = np.linalg.norm(p.observe().xy_m[0] - x0)
    assert dist == pytest.approx(d_stop, rel=0.01)
    # then it stays put: velocity exactly zero, no drift, no sign chatter, for 5 s
    x_stop = p.observe().xy_m[0].copy()
    for _ in range(int(5 / DT)):
        p.step(zero)
        assert np.all(p.data.qvel == 0.0)
    assert np.array_equal(p.observe().xy_m[0], x_stop)


@pytest.mark.no_loop
def test_stiction_below_breakaway_every_direction():
    # 24 rovers, each pushed in its own direction at 0.95 mu m g, for 10 s
    n, mu, m = 24, 0.3, 30.0
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rovers = [{"name": f"r{i}", "mass_kg": m, "f_max_n": 45.0, "start_xy_m": [3.0 * i, 0.0]}
              for i in range(n)]
    p = make_plant({"rovers": rovers}, mu=mu, beta=0.28)
    x0 = p.observe().xy_m.copy()
    f = 0.95 * mu * m * G * np.c_[np.cos(angles), np.sin(angles)]
    run(p, f, int(10 / DT))
    disp = np.linalg.norm(p.observe().xy_m - x0, axis=1)
    assert disp.max() < 1e-6
    assert np.all(p.observe().v_m_s == 0.0)


@pytest.mark.no_loop
@pytest.mark.parametrize("angle_deg", [0.0, 45.0, 200.0])
def test_breakaway_acceleration(angle_deg):
    # |F| > mu m g from rest: a = (|F| - mu m g) / m   (beta = 0 isolates Coulomb)
    m, mu = 30.0, 0.3
    a = math.radians(angle_deg)
    u = np.array([math.cos(a), math.sin(a)])
    fmag = 40.0  # > mu m g = 33.3 N
    p = make_plant(one_rover(m, 45.0), mu=mu, beta=0.0)
    steps = 200
    run(p, fmag * u, steps)
    acc = p.observe().v_m_s[0] / (steps * DT)
    expected = (fmag - mu * m * G) / m
    assert np.linalg.norm(acc) == pytest.approx(expected, rel=5e-3)
    assert np.allclose(acc / np.linalg.norm(acc), u, atol=1e-9)


@pytest.mark.no_loop
@settings(max_examples=60, deadline=None)
@given(fx=st.floats(-1e4, 1e4), fy=st.floats(-1e4, 1e4))
def test_applied_force_never_exceeds_fmax(fx, fy):
    p = _SAT_PLANT
    p.step(np.array([[fx, fy], [fy, fx], [fx, fx]]))
    norms = np.linalg.norm(p.f_applied_n, axis=1)
    assert np.all(norms <= p.f_max_n)
    # and MuJoCo's own actuator forces agree with what the plant reports
    act = p.data.actuator_force.reshape(3, 2)
    assert np.all(np.linalg.norm(act, axis=1) <= p.f_max_n)
    assert np.allclose(act, p.f_applied_n, rtol=0, atol=1e-12)
    d = np.linalg.norm(np.array([[fx, fy], [fy, fx], [fx, fx]]), axis=1)
    assert np.array_equal(p.saturated, d >= p.f_max_n)


_SAT_PLANT = make_plant({"rovers": [
    {"name": f"r{i}", "mass_kg": 30.0, "f_max_n": fm, "start_xy_m": [3.0 * i, 0.0]}
    for i, fm in enumerate((45.0, 90.0, 30.0))]})


def test_diagonal_command_is_limited_on_the_norm_not_the_box():
    p = make_plant(one_rover(30.0, 45.0))
    p.step(np.array([[1000.0, 1000.0]]))
    f = p.f_applied_n[0]
    assert np.linalg.norm(f) == pytest.approx(45.0, rel=1e-12)
    assert f[0] == pytest.approx(45.0 / math.sqrt(2), rel=1e-12)  # a box would give 45 per axis


@pytest.mark.no_loop
def test_zone_border_step_change():
    # constant drive east across x = 2: the truth flips exactly where x crosses 2
    p = make_plant(one_rover(30.0, 45.0, xy=(0.0, 0.0)), patch_map(2.0, 0.3, 0.28))
    f = np.array([[40.0, 0.0]])
    seen = []
    for _ in range(6000):
        obs = p.observe()
        seen.append((obs.xy_m[0, 0], obs.mu[0], obs.beta_s_per_m[0], obs.zone[0]))
        p.step(f)
    x, mu, beta, zone = map(np.array, zip(*seen, strict=True))
    assert x.max() > 2.5 and x.min() < 1.0
    inside = x >= 2.0
    assert np.array_equal(zone == 1, inside)
    assert np.all(mu[inside] == 0.3) and np.all(mu[~inside] == 0.1)
    assert np.all(beta[inside] == 0.28) and np.all(beta[~inside] == 0.07)


@pytest.mark.no_loop
def test_obstacle_blocks_a_rover():
    tm = terrain_from_dict({
        "default": {"name": "easy", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
        "zones": [{"name": "crater", "kind": "obstacle", "shape": "circle",
                   "center_m": [5.0, 0.0], "radius_m": 2.0}],
    })
    p = make_plant(one_rover(30.0, 45.0, xy=(0.0, 0.0), radius_m=0.3), tm)
    run(p, [45.0, 0.0], int(8 / DT))
    x = p.observe().xy_m[0, 0]
    # without the crater it would be ~20 m east; the hull (0.3 m) stops at the rim (x = 2.7)
    assert x < 2.7 + 0.01
    assert x > 2.5
    assert p.observe().speed_m_s[0] < 1e-3
    assert p.contacts().tolist() == [True]


def test_collision_is_an_event():
    from rover_mj.scenario import scenario_from_dict
    from rover_mj.sim import Simulation

    tm = terrain_from_dict({
        "default": {"name": "easy", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
        "zones": [{"name": "rock", "kind": "obstacle", "shape": "circle",
                   "center_m": [0.0, 6.0], "radius_m": 1.0}]})
    sc = scenario_from_dict({"rovers": [{"name": "solo", "radius_m": 0.3}],
                             "phases": [{"kind": "straight", "duration_s": 12, "speed_m_s": 1.0}]})
    res = Simulation(sc, terrain=tm).run(log_every=10)
    hits = res.events_of("collision")
    assert len(hits) == 1 and hits[0].rover == "solo"
    # it touches when its hull reaches the rock: y = 6 - 1 - 0.3 (within a step's travel)
    i = int(np.searchsorted(res.t_s, hits[0].t_s))
    assert res.xy_m[i, 0, 1] == pytest.approx(4.7, abs=0.02)


@pytest.mark.no_loop
def test_same_inputs_bit_identical():
    def trajectory():
        p = make_plant({"rovers": [
            {"name": "a", "start_xy_m": [0.0, 0.0]}, {"name": "b", "start_xy_m": [1.0, 3.0]}]},
            patch_map(1.0, 0.3, 0.28))
        out = []
        for k in range(3000):
            f = np.array([[40.0 * math.cos(k * 1e-3), 30.0], [-20.0, 44.0 * math.sin(k * 2e-3)]])
            p.step(f)
            out.append(p.data.qpos.copy())
        return np.array(out)

    assert np.array_equal(trajectory(), trajectory())


@pytest.mark.no_loop
@pytest.mark.parametrize("n", [1, 3, 100])
def test_worlds_compile_and_step(n):
    rovers = [{"name": f"r{i}", "start_xy_m": [3.0 * (i % 10), 3.0 * (i // 10)]} for i in range(n)]
    p = make_plant({"rovers": rovers})
    assert p.model.nu == 2 * n and p.n == n
    run(p, [40.0, 0.0], 100)
    assert np.all(p.observe().v_m_s[:, 0] > 0)
    assert np.all(np.isfinite(p.data.qpos))


@pytest.mark.no_loop
@pytest.mark.parametrize("beta", [1e4, 1e300])
def test_a_stiff_viscous_patch_is_stable(beta):
    """beta g dt = 37 and 3.7e297, far beyond an explicit step's limit of 2 (beta > 540 s/m
    here): the implicit viscous force (docs/physics.md) holds the rover to Eq. 68's crawl on
    the patch, never accelerates it, and keeps MuJoCo's state sane (no warning, no reset).
    Explicitly, beta = 1e4 threw a rover off the patch at 20 m/s and 1e300 reset the data."""
    m, fmax, mu = 30.0, 45.0, 0.1
    v_bar = (fmax - mu * m * G) / (beta * m * G)  # Eq. 68: 3.0e-5 m/s, 3.0e-301 m/s
    p = make_plant(one_rover(m, fmax, xy=(1.5, 0.0)), patch_map(2.0, mu, beta))
    speeds, t = [], []
    for _ in range(4000):  # 4 s at F_max east: 0.5 s to the border, then onto the patch
        obs = p.observe()
        speeds.append(obs.speed_m_s[0])
        t.append(obs.t_s)
        p.step(np.array([[3 * fmax, 0.0]]))
    speeds, t = np.array(speeds), np.array(t)
    assert np.all(np.diff(t) > 0), "time never jumps back (no MuJoCo reset)"
    assert np.all(np.isfinite(speeds)) and speeds.max() < 1.0  # 0.97 m/s at the border
    obs = p.observe()
    assert obs.zone[0] == 1, "it entered the patch"
    assert obs.speed_m_s[0] == pytest.approx(v_bar, rel=1e-6)  # steady: exactly Eq. 68
    warnings = p.world.data.warning
    assert all(w.number == 0 for w in warnings)
