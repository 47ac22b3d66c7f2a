"""The wheeled rover (model "diff_drive") alone against closed forms.

Terrain acts at the wheel hinges (rolling resistance mu m g r / 2 and damping beta m g r^2 / 2
per wheel), so straight ahead the resistance is (mu + beta v) m g as for the point mass, but
the rover accelerates with its *effective* mass M_v = m + wheel spin inertia / r^2 (> m):

* steady speed on a saturating patch: F_max = (mu + beta v) m g, Eq. 68, independent of M_v;
* coast-down: M_v v' = -(mu + beta v) m g, so t_stop = (M_v / m) ln(1 + beta v0 / mu) / (beta g).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from conftest import G, make_plant, patch_map

from rover_mj.errors import InputError
from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation
from rover_mj.terrain import terrain_from_dict

DT = 0.001


def wheeled(n: int = 1, **extra) -> dict:
    return {"rovers": [{"name": f"r{i}", "model": "diff_drive", "mass_kg": 30.0, "f_max_n": 45.0,
                        "start_xy_m": [4.0 * i, 0.0], "start_heading_deg": 0.0, **extra}
                       for i in range(n)]}


def group(plant):
    (g, _), = plant.world.groups
    return g


def test_effective_mass_is_above_the_body_mass():
    g = group(make_plant(wheeled()))
    # two solid-disc wheels of 5 % m each: M_v = m + 2 (m_w r^2 / 2) / r^2 = 1.05 m
    assert g.mass_kg[0] == pytest.approx(30.0, rel=1e-12)
    assert g.effective_mass_kg[0] == pytest.approx(31.5, rel=1e-9)


@pytest.mark.no_loop
def test_steady_speed_on_patch_matches_eq68():
    m, fmax, mu, beta = 30.0, 45.0, 0.3, 0.28
    v_bar = (fmax - mu * m * G) / (beta * m * G)  # Eq. 68: 0.3764 m/s (M_v does not enter)
    p = make_plant(wheeled(start_xy_m=[-1.0, 0.0]), patch_map(0.0, mu, beta))
    f = np.array([[3.0 * fmax, 0.0]])  # saturates: both wheels at tau_max, drive force F_max
    on_patch = 0
    while on_patch < int(10.0 / DT):  # 10 s on the patch: ~10 time constants M_v / (beta m g)
        sat = p.step(f)
        on_patch += int(p.observe().zone[0] == 1)
    assert sat[0]
    assert np.allclose(np.abs(p.data.ctrl), 0.5 * fmax * 0.1, rtol=1e-12)
    assert p.observe().speed_m_s[0] == pytest.approx(v_bar, rel=0.01)
    assert p.observe().speed_m_s[0] == pytest.approx(v_bar, rel=1.5e-3)  # measured: -0.08 %


@pytest.mark.no_loop
@pytest.mark.parametrize("mu,beta", [(0.1, 0.07), (0.2, 0.14), (0.3, 0.28)])
def test_coast_down_stop_time(mu, beta):
    p = make_plant(wheeled(), mu=mu, beta=beta)
    g = group(p)
    v0, r = 1.0, 0.1
    p.data.qvel[0] = v0  # chassis forward, wheels rolling without slip
    p.data.qvel[6:8] = v0 / r
    mujoco.mj_step1(p.model, p.data)
    p._read()
    zero = np.zeros((1, 2))
    steps = 0
    while p.observe().speed_m_s[0] > 1e-3:
        p.step(zero)
        steps += 1
        assert steps < 10 / DT
    t_stop = g.effective_mass_kg[0] / g.mass_kg[0] * math.log(1.0 + beta * v0 / mu) / (beta * G)
    assert steps * DT == pytest.approx(t_stop, rel=0.03)  # measured within 0.15 %


@pytest.mark.no_loop
def test_no_drift_at_rest_under_a_push_below_breakaway():
    # four rovers, each pushed (after settling) in its own direction relative to its heading,
    # scaled so that the larger wheel torque is 90 % of the wheel's breakaway mu m g r / 2
    mu, beta, m, r, b, d = 0.3, 0.28, 30.0, 0.1, 0.25, 0.3
    angles = np.radians([0.0, 45.0, 90.0, 180.0])
    p = make_plant(wheeled(len(angles)), mu=mu, beta=beta)
    g = group(p)
    zero = np.zeros((len(angles), 2))
    for _ in range(500):
        p.step(zero)
    x0 = p.observe().xy_m.copy()
    u = np.c_[np.cos(angles), np.sin(angles)]
    t_sum = r * g.effective_mass_kg * u[:, 0] / m  # wheel torques per newton at rest
    t_diff = r / b * g.yaw_inertia_kg_m2 * u[:, 1] / (m * d)
    per_wheel = 0.5 * np.maximum(np.abs(t_sum + t_diff), np.abs(t_sum - t_diff))
    f = (0.9 * 0.5 * mu * m * G * r / per_wheel)[:, None] * u
    for _ in range(int(10 / DT)):
        p.step(f)
    assert np.all(np.abs(p.data.ctrl) < 0.5 * mu * m * G * r)  # still below breakaway
    drift = np.linalg.norm(p.observe().xy_m - x0, axis=1)
    assert drift.max() < 1e-3  # measured 0.31-0.48 mm


def test_circle_of_5_m_radius():
    sc = scenario_from_dict({
        "uniform_mu": 0.1, "uniform_beta_s_per_m": 0.07,
        "rovers": [{"name": "solo", "model": "diff_drive", "start_heading_deg": 90.0}],
        "phases": [{"kind": "straight", "duration_s": 5, "speed_m_s": 1.0},
                   {"kind": "turn", "duration_s": 40, "turn_radius_m": 5.0}]})
    res = Simulation(sc).run(log_every=10)
    sel = res.t_s > 12.0  # the turn ramp is over; more than one full revolution (31 s)
    x, y = res.xy_m[sel, 0, 0], res.xy_m[sel, 0, 1]
    a = np.c_[2 * x, 2 * y, np.ones_like(x)]
    cx, cy, k = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    radius = math.sqrt(k + cx * cx + cy * cy)
    assert radius == pytest.approx(5.0, rel=0.02)  # measured 5.002 m
    assert np.ptp(np.hypot(x - cx, y - cy)) < 0.01 * 5.0


@pytest.mark.parametrize("key,value", [("wheel_radius_m", 0.0), ("track_m", -0.5),
                                       ("com_offset_m", -0.05), ("com_offset_m", 0.0),
                                       ("lookahead_m", 0.0)])
def test_bad_wheeled_parameters_are_refused(key, value):
    with pytest.raises(InputError) as err:
        scenario_from_dict(wheeled(**{key: value}))
    assert err.value.key == f"rovers[0].{key}"
    assert "diff_drive" in err.value.message


@pytest.mark.no_loop
def test_terrain_is_taken_under_each_wheel():
    """A rover astride a zone border: each wheel hinge gets the resistance of its own zone.

    Heading +X, the border is y = 0 with the patch (mu 0.3, beta 0.28) on the right (y < 0):
    the right wheel (y = -b) is on the patch, the left (y = +b) and the look-ahead point
    (y = 0+) on easy ground. Driven open-loop with equal torques, the extra drag on the right
    turns the rover right (clockwise), as a real vehicle would.
    """
    m, r = 30.0, 0.1
    border = terrain_from_dict({
        "default": {"name": "easy", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
        "zones": [{"name": "patch", "kind": "saturating", "mu": 0.3, "beta_s_per_m": 0.28,
                   "shape": "rectangle", "center_m": [0.0, -500.0], "size_m": [1000.0, 1000.0]}]})
    p = make_plant(wheeled(start_xy_m=[0.0, 0.001]), border)
    p.step(np.zeros((1, 2)))
    g = group(p)
    right, left = g._dofs[0]
    assert p.observe().zone[0] == 0  # the controlled point is on easy ground
    assert p.model.dof_frictionloss[right] == pytest.approx(0.3 * m * G * r / 2, rel=1e-12)
    assert p.model.dof_frictionloss[left] == pytest.approx(0.1 * m * G * r / 2, rel=1e-12)
    assert p.model.dof_damping[right] == pytest.approx(0.28 * m * G * r * r / 2, rel=1e-12)
    assert p.model.dof_damping[left] == pytest.approx(0.07 * m * G * r * r / 2, rel=1e-12)
    # open loop, equal torques 0.8 tau_max on both wheels: it yaws towards the draggier side
    tau = 0.8 * 0.5 * 45.0 * r
    for _ in range(2000):  # the plant's own step would overwrite ctrl: terrain by hand
        p.data.ctrl[g._act[0]] = tau
        mujoco.mj_step(p.model, p.data)
        g.probe_points(p._groups[0][2][0])
        xy, mu, beta, zone = p._groups[0][2][:4]  # (then the elevation scratch)
        p.terrain.lookup_into(xy.reshape(-1, 2), mu.reshape(-1), beta.reshape(-1), zone.reshape(-1))
        g.apply_terrain(mu, beta)
    mujoco.mj_forward(p.model, p.data)
    p._read()
    # turned clockwise; with one zone under both wheels it would go straight (symmetric).
    # Measured -1.70 rad: the right wheel's friction (1.67 N m) nearly eats its 1.8 N m torque,
    # so the rover pivots about it
    assert p.observe().heading_rad[0] < -0.5
