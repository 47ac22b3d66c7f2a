"""Slopes (docs/terrain-maps.md "Elevation", docs/physics.md "Slopes"): a map's ramps and
height grid, and the point mass on them: gravity along the ground, friction under the
normal load m g cos(theta), against the closed forms of Eq. 68 on a grade and of a block on
an incline."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import make_plant

from rover_mj.errors import InputError
from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation
from rover_mj.terrain import load_terrain_map, terrain_from_dict

G, MU, BETA = 3.7, 0.1, 0.07
M, F_MAX = 30.0, 45.0
GROUND = {"name": "ground", "kind": "easy", "mu": MU, "beta_s_per_m": BETA}


def ramp_map(grade_deg: float, uphill_deg: float = 0.0, mu: float = MU, beta: float = BETA):
    """A plane: one ramp 5 km long, the origin in its middle."""
    a = math.radians(uphill_deg)
    return terrain_from_dict({"default": dict(GROUND, mu=mu, beta_s_per_m=beta),
                              "elevation": {"ramps": [{
                                  "name": "plane",
                                  "start_m": [-2500.0 * math.cos(a), -2500.0 * math.sin(a)],
                                  "uphill_deg": uphill_deg, "length_m": 5000.0,
                                  "grade_deg": grade_deg}]}})


def eq68_on_grade(grade_deg: float, f_max_n: float = F_MAX, m: float = M) -> float:
    """v_bar = (F_max - mu m g cos(theta) - m g sin(theta)) / (beta m g cos(theta))."""
    th = math.radians(grade_deg)
    return ((f_max_n - MU * m * G * math.cos(th) - m * G * math.sin(th))
            / (BETA * m * G * math.cos(th)))


SOLO = {"rovers": [{"name": "solo", "start_heading_deg": 0.0, "f_max_n": F_MAX, "mass_kg": M}]}


# -- the map ----------------------------------------------------------------------------------
def test_ramps_and_grid_give_height_and_gradient():
    """A ramp rises tan(theta) per metre across its strip and keeps its top height; a grid
    is bilinear (exact on a plane) and flat beyond its edge; they add."""
    tm = terrain_from_dict({"default": GROUND, "elevation": {
        "ramps": [{"name": "up", "start_m": [10.0, 0.0], "uphill_deg": 0.0, "length_m": 20.0,
                   "grade_deg": 10.0},
                  {"name": "down", "start_m": [30.0, 0.0], "uphill_deg": 0.0, "length_m": 10.0,
                   "grade_pct": -10.0}],
        "grid_m": [[0.0, 1.0, 2.0], [0.5, 1.5, 2.0]], "cell_m": 2.0, "origin_m": [-10.0, 0.0]}})
    t10 = math.tan(math.radians(10.0))
    h, g = tm.elevation.at(np.array([[0.0, 5.0], [15.0, 0.0], [35.0, 0.0], [50.0, 0.0],
                                     [-9.0, 1.0], [-30.0, 1.0]]))
    grid_far = 2.0  # beyond the grid's +x edge: its last column, 2 m at every y
    assert h[0] == pytest.approx(grid_far) and g[0] == pytest.approx([0.0, 0.0])
    assert h[1] == pytest.approx(grid_far + 5.0 * t10) and g[1] == pytest.approx([t10, 0.0])
    assert h[2] == pytest.approx(grid_far + 20.0 * t10 - 0.5)
    assert g[2] == pytest.approx([-0.1, 0.0])
    assert h[3] == pytest.approx(grid_far + 20.0 * t10 - 1.0) and g[3] == pytest.approx([0, 0])
    # inside the grid: bilinear at (x, y) = (-9, 1): tx = 0.5, ty = 0.5 of cell (0, 0)
    assert h[4] == pytest.approx(0.25 * (0.0 + 1.0 + 0.5 + 1.5))
    assert g[4] == pytest.approx([0.5, 0.25])
    assert h[5] == pytest.approx(0.25) and g[5] == pytest.approx([0.0, 0.25])  # x clamped
    back = terrain_from_dict(tm.to_dict())
    assert np.array_equal(back.elevation.at(np.array([[15.0, 0.0]]))[0], h[1:2])


def test_a_grid_from_a_npy_file(tmp_path):
    grid = np.array([[0.0, 1.0], [2.0, 3.0]])
    np.save(tmp_path / "dem.npy", grid)
    (tmp_path / "map.toml").write_text(
        '[default]\nname = "g"\nkind = "easy"\nmu = 0.1\nbeta_s_per_m = 0.07\n'
        '[elevation]\ngrid_file = "dem.npy"\ncell_m = 10.0\n')
    tm = load_terrain_map(tmp_path / "map.toml")
    h, g = tm.elevation.at(np.array([[5.0, 5.0]]))
    assert h[0] == pytest.approx(1.5) and g[0] == pytest.approx([0.1, 0.2])


@pytest.mark.no_loop
@pytest.mark.parametrize(("elevation", "key", "words"), [
    ({"grid_m": [[0.0, float("nan")], [0.0, 0.0]], "cell_m": 1.0}, "elevation.grid_m[0][1]",
     "finite"),
    ({"grid_m": [0.0, 1.0], "cell_m": 1.0}, "elevation.grid_m", "2-D"),
    ({"grid_m": [[0.0, 1.0]], "cell_m": 1.0}, "elevation.grid_m", "2 x 2"),
    ({"grid_m": [[0.0, 1.0], [0.0]], "cell_m": 1.0}, "elevation.grid_m", "same length"),
    ({"grid_m": [[0.0, 1.0], [0.0, 1.0]], "cell_m": 0.0}, "elevation.cell_m", "> 0"),
    ({"grid_m": [[0.0, 1.0], [0.0, 1.0]]}, "elevation.cell_m", "needs cell_m"),
    ({"grid_m": [[0.0, 10.0], [0.0, 10.0]], "cell_m": 1.0}, "elevation.cell_m", "84.3 deg"),
    ({"cell_m": 1.0}, "elevation.cell_m", "there is none"),
    ({"ramps": [{"name": "r", "start_m": [0, 0], "uphill_deg": 0, "length_m": 5,
                 "grade_deg": 90}]}, "elevation.ramps[0].grade_deg", "at or beyond"),
    ({"ramps": [{"name": "r", "start_m": [0, 0], "uphill_deg": 0, "length_m": 5,
                 "grade_deg": 5, "grade_pct": 5}]}, "elevation.ramps[0].grade_deg",
     "exactly one"),
    ({"ramps": [{"name": "r", "start_m": [0, 0], "uphill_deg": 0, "length_m": -5,
                 "grade_deg": 5}]}, "elevation.ramps[0].length_m", "> 0"),
    ({"ramps": [{"name": "r", "start_m": [0, 0], "uphil_deg": 0, "length_m": 5,
                 "grade_deg": 5}]}, "elevation.ramps[0].uphil_deg", "uphill_deg"),
    ({"grid": [[0.0]]}, "elevation.grid", "unknown key"),
])
def test_bad_elevation_is_refused(elevation, key, words):
    with pytest.raises(InputError) as info:
        terrain_from_dict({"default": GROUND, "elevation": elevation}, source="m.toml")
    assert info.value.key == key and words in str(info.value), str(info.value)


def test_a_grid_beyond_the_node_limit_is_refused_before_it_is_read(tmp_path):
    from rover_mj.elevation import MAX_GRID_NODES

    side = int(math.isqrt(MAX_GRID_NODES)) + 1
    header_only = np.lib.format.open_memmap(tmp_path / "big.npy", mode="w+", dtype=np.float32,
                                            shape=(side, side))
    del header_only
    (tmp_path / "map.toml").write_text(
        '[default]\nname = "g"\nkind = "easy"\nmu = 0.1\nbeta_s_per_m = 0.07\n'
        '[elevation]\ngrid_file = "big.npy"\ncell_m = 1.0\n')
    with pytest.raises(InputError, match="nodes allowed") as info:
        load_terrain_map(tmp_path / "map.toml")
    assert info.value.key == "elevation.grid_file"


# -- the point mass on a grade -----------------------------------------------------------------
@pytest.mark.no_loop
@pytest.mark.slow
@pytest.mark.parametrize("uphill_deg", [0.0, 135.0])
@pytest.mark.parametrize(("grade_deg", "up"), [(15.0, True), (15.0, False), (5.0, True)])
def test_pushed_at_f_max_the_point_mass_reaches_eq68_on_the_grade(grade_deg, up, uphill_deg):
    """A constant force far above F_max along the fall line: saturated at F_max, the rover
    settles where F_max = mu m g cos(theta) + m g sin(theta) + beta m g cos(theta) v
    (uphill; the sine's sign flips downhill): 0.739 m/s up 15 deg, 8.395 m/s down it. Within
    0.5 % (measured 3e-7 relative after 60 s: the implicit viscous step is exact at steady
    state); in any direction of the plane."""
    p = make_plant(SOLO, terrain=ramp_map(grade_deg, uphill_deg))
    a = math.radians(uphill_deg)
    u = np.array([math.cos(a), math.sin(a)]) * (1.0 if up else -1.0)
    f = 1000.0 * u[None, :]
    for _ in range(60_000):
        p.step(f)
    v = p.observe().v_m_s[0]
    expected = eq68_on_grade(grade_deg if up else -grade_deg)
    assert float(v @ u) == pytest.approx(expected, rel=0.005)
    assert abs(float(v @ np.array([-u[1], u[0]]))) < 1e-9  # no drift across the fall line
    assert p.saturated[0]


@pytest.mark.no_loop
@pytest.mark.parametrize(("grade_deg", "mu"), [(5.0, 0.1), (5.7, 0.1), (10.0, 0.1),
                                               (20.0, 0.3)])
def test_at_rest_it_holds_when_tan_theta_below_mu_and_slides_otherwise(grade_deg, mu):
    """No force: a block on an incline. It holds (exactly at rest: stiction) when tan(theta)
    < mu; otherwise it slides down with a = g (sin(theta) - mu cos(theta)), within 0.5 %
    (beta = 0 here, so nothing else acts; the Euler step is exact for constant a)."""
    p = make_plant(SOLO, terrain=ramp_map(grade_deg, mu=mu, beta=0.0))
    zero = np.zeros((1, 2))
    x0 = p.observe().xy_m.copy()
    for _ in range(2000):  # 2 s
        p.step(zero)
    th = math.radians(grade_deg)
    v = p.observe().v_m_s[0]
    if math.tan(th) < mu:  # (the first step moves it by rounding only: 1e-19 m)
        assert np.all(v == 0.0) and np.abs(p.observe().xy_m - x0).max() < 1e-12
    else:
        a = G * (math.sin(th) - mu * math.cos(th))
        assert -v[0] / 2.0 == pytest.approx(a, rel=0.005) and v[1] == 0.0


def test_the_compiled_loop_drives_the_same_grade():
    """A leader alone commanded 1.5 m/s up 15 deg, the speed rule off: its PI saturates and
    it settles at the slope's Eq. 68 (0.739 m/s) in the compiled step, within 0.5 %."""
    d = dict(SOLO, coordination={"speed_adaptation": False},
             phases=[{"kind": "straight", "speed_m_s": 1.5, "duration_s": 40.0}])
    sim = Simulation(scenario_from_dict(d), ramp_map(15.0))
    r = sim.run()
    assert sim.loop.python_steps == 0
    assert np.hypot(*r.v_m_s[-1, 0]) == pytest.approx(eq68_on_grade(15.0), rel=0.005)
    # the rover's height follows the ramp: h = tan(theta) (x + 2500)
    assert sim.plant.z_m[0] == pytest.approx(math.tan(math.radians(15.0))
                                             * (r.xy_m[-1, 0, 0] + 2500.0), rel=1e-3)


def test_flat_ground_is_bit_identical_with_an_empty_elevation():
    """A map with [elevation] but no ramp and no grid is flat: the slope path (slope 0,
    cos 1) gives the very same run as a map without elevation."""
    d = dict(SOLO, phases=[{"kind": "straight", "speed_m_s": 1.0, "duration_s": 5.0},
                           {"kind": "turn", "turn_rate_rad_s": 0.1, "duration_s": 5.0}])
    flat = terrain_from_dict({"default": GROUND})
    empty = terrain_from_dict({"default": GROUND, "elevation": {}})
    a = Simulation(scenario_from_dict(d), flat).run()
    b = Simulation(scenario_from_dict(d), empty).run()
    assert np.array_equal(a.xy_m, b.xy_m) and np.array_equal(a.v_m_s, b.v_m_s)


# -- the slope estimator ---------------------------------------------------------------------
K_N = 16.0  # the follower's k_n (the default)


def lane_map(grade_deg: float, psi_deg: float):
    """A cross-slope under the follower's lane only: a 3 m strip 1-4 m right of the leader's
    straight line at heading psi, rising to the left (towards the leader's lane)."""
    a = math.radians(psi_deg + 90.0)
    return terrain_from_dict({"default": GROUND, "elevation": {"ramps": [{
        "name": "lane", "start_m": [-4.0 * math.cos(a), -4.0 * math.sin(a)],
        "uphill_deg": psi_deg + 90.0, "length_m": 3.0, "grade_deg": grade_deg}]}})


def lane_run(psi_deg: float, estimate_slope: bool, grade_deg: float = 5.0):
    p = math.radians(psi_deg)
    right = [2.5 * math.sin(p), -2.5 * math.cos(p)]
    d = {"rovers": [{"name": "leader", "start_heading_deg": psi_deg},
                    {"name": "f1", "start_xy_m": right, "start_heading_deg": psi_deg,
                     "estimate_slope": estimate_slope}],
         "phases": [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 60.0}]}
    return Simulation(scenario_from_dict(d), lane_map(grade_deg, psi_deg)).run(log_every=10)


@pytest.fixture(scope="module")
def lane_runs():
    return {(psi, est): lane_run(psi, est) for psi in (0.0, 45.0) for est in (False, True)}


def test_without_the_estimator_a_cross_slope_leaves_the_closed_form_error(lane_runs):
    """Heading 0, the follower's lane on a 5 deg cross-slope, the leader's flat. Across the
    track every regressor of Eqs. 45-48 is 0 (s_y = v_y = 0), so nothing learns the pull;
    the error dynamics e_dd + c e_d + k e = Delta settle at e_y = Delta / k,
    Delta = g (grade_0 - grade_n) = g sin(5 deg) = 0.3225 m/s^2: e_y = 2.0155 cm (measured
    2.0155 cm, to 1e-7 m; bound 1 %). The formation error is then 0.81 %."""
    r = lane_runs[(0.0, False)]
    delta = G * math.sin(math.radians(5.0))
    assert r.e_m[-1, 0, 1] == pytest.approx(delta / K_N, rel=0.01)
    assert r.formation_error[-1] == pytest.approx(delta / K_N / 2.5, rel=0.01)
    assert not r.saturated[:, 1].any()


def test_with_the_estimator_the_error_goes_to_zero_and_it_learns_the_grade(lane_runs):
    """The same with estimate_slope: the estimate converges to Delta = 0.3225 m/s^2 (within
    1 %) and the error to 0 (below 1e-6 m)."""
    r = lane_runs[(0.0, True)]
    assert r.slope_hat[-1, 0, 1] == pytest.approx(G * math.sin(math.radians(5.0)), rel=0.01)
    assert np.hypot(*r.e_m[-1, 0]) < 1e-6
    assert r.formation_error[-1] < 1e-6


def test_theorem1_holds_with_the_estimator_on_the_grade(lane_runs):
    """V_n with the estimator's term |Delta_tilde|^2 / (2 gamma) and the friction truth under
    the normal load (mu cos(theta), beta cos(theta)) never rises on the constant grade
    (after the 5 s start, past its speed ramp): at headings 0 and 45 deg, every logged
    10 ms step, within 1e-12 of round-off (measured 2e-17). Without the estimator V, whose
    model then lacks the grade, rises by 4.5e-6 at 45 deg: the check can fail."""
    for psi in (0.0, 45.0):
        r = lane_runs[(psi, True)]
        v = r.lyapunov[r.t_s > 5.0, 0]
        assert np.diff(v).max() <= 1e-12, psi
    v = lane_runs[(45.0, False)].lyapunov[lane_runs[(45.0, False)].t_s > 5.0, 0]
    assert np.diff(v).max() > 1e-7


def test_at_45_deg_the_friction_estimates_absorb_the_grade_without_the_estimator(lane_runs):
    """Where the regressors s_nj are not 0 (heading 45 deg) the Coulomb estimates take the
    constant pull as a bias: the error still goes to 0 (below 1e-9 m), but the estimates
    settle away from the truth (mu_hat_n off by more than 0.02), where with the estimator
    they stay within 0.02 of it."""
    off = lane_runs[(45.0, False)]
    on = lane_runs[(45.0, True)]
    assert np.hypot(*off.e_m[-1, 0]) < 1e-9
    assert np.abs(off.theta[-1, 0, 0] - MU).max() > 0.02
    assert np.abs(on.theta[-1, 0, 0] - MU).max() < 0.02


def test_a_leader_saturated_on_a_grade_settles_at_eq68_under_the_speed_rule():
    """A lone leader commanded 1.5 m/s up 15 deg with speed adaptation on: it saturates,
    reports, and the speed rule brings its command down to what it can do. It settles at
    the slope's Eq. 68, 0.739 m/s, within 0.5 % (measured 0.02 %), without the fleet
    stopping. Before its own report held its last drive-limited speed (docs/slopes.md,
    "The leader's own report"), the report followed its own slowing and the speed rule ran
    it down to "impassable" within a second."""
    d = dict(SOLO, phases=[{"kind": "straight", "speed_m_s": 1.5, "duration_s": 60.0}])
    r = Simulation(scenario_from_dict(d), ramp_map(15.0)).run(log_every=10)
    assert not r.events_of("impassable")
    late = r.t_s > 40.0
    speed = np.hypot(r.v_m_s[late, 0, 0], r.v_m_s[late, 0, 1])
    assert speed.mean() == pytest.approx(eq68_on_grade(15.0), rel=0.005)
    assert r.saturated[late, 0].any()  # it rides its limit


def test_a_start_on_a_grade_the_rover_cannot_climb_warns(tmp_path):
    """A rover that starts on a grade steeper than it can climb (F_max <= m g (sin theta +
    mu cos theta)) or hold gets one warning line naming it; the others none."""
    from rover_mj.errors import InputWarning
    from rover_mj.scenario import load_scenario

    (tmp_path / "map.toml").write_text(
        '[default]\nname = "g"\nkind = "easy"\nmu = 0.1\nbeta_s_per_m = 0.07\n'
        '[[elevation.ramps]]\nname = "wall"\nstart_m = [5.0, -50.0]\nuphill_deg = 0.0\n'
        'length_m = 100.0\ngrade_deg = 40.0\n')
    (tmp_path / "s.toml").write_text(
        'terrain_map = "map.toml"\n'
        '[[rovers]]\nname = "flat"\nstart_xy_m = [0.0, 0.0]\n'
        '[[rovers]]\nname = "weak"\nstart_xy_m = [10.0, 0.0]\nmass_kg = 30.0\nf_max_n = 45.0\n'
        '[[phases]]\nkind = "stop"\nduration_s = 1.0\n')
    with pytest.warns(InputWarning) as caught:
        load_scenario(tmp_path / "s.toml")
    texts = [str(w.message) for w in caught if issubclass(w.category, InputWarning)]
    assert len(texts) == 1 and "rovers[1].start_xy_m" in texts[0] and "weak" in texts[0]
    assert "cannot" in texts[0] and "40.0 deg" in texts[0]


# -- wheeled rovers on the heightfield -----------------------------------------------------------
WHEELED = {"rovers": [{"name": "solo", "model": "diff_drive", "start_heading_deg": 0.0,
                       "mass_kg": M, "f_max_n": F_MAX}],
           "phases": [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 60.0}]}


@pytest.mark.no_loop
@pytest.mark.slow
def test_a_wheeled_rover_climbs_a_10_deg_heightfield_at_eq68():
    """The elevation becomes a MuJoCo hfield; the diff-drive rover drives up it under
    MuJoCo's gravity, pushed at F_max (its torque limit, 2 tau / r = F_max). Its terrain
    acts at the wheel hinges under the normal load at each wheel (rolling resistance
    mu m g cos(theta) r / 2 per wheel, viscous beta m g cos(theta) r^2 / 2 times the
    wheel's rate), so along the slope it settles at the slope's Eq. 68,
    (F_max - mu m g cos - m g sin) / (beta m g cos) = 1.933 m/s for 30 kg (the mass gravity
    pulls on, wheels included; the effective mass M_v = 31.5 kg, with the wheels' spin,
    sets only the transient). The logged speed is horizontal, so along the slope it is
    v / cos(theta). Within 3 % (measured 2.1 % low, in the Python step; the compiled step
    runs the same kernels); on flat ground the same push gives Eq. 68 within 0.15 %."""
    p = make_plant(WHEELED, terrain=ramp_map(10.0))
    f = np.array([[500.0, 0.0]])
    for _ in range(30_000):
        p.step(f)
    th = math.radians(10.0)
    v_slope = p.observe().v_m_s[0, 0] / math.cos(th)
    assert v_slope == pytest.approx(eq68_on_grade(10.0), rel=0.03)
    assert math.degrees(p.tilt_rad()[0]) == pytest.approx(10.0, abs=0.2)  # on the slope
    assert p.saturated[0]


def test_a_wheeled_rover_that_tips_over_is_an_event():
    """Facing up 50 deg at full drive, the diff-drive rover (front caster, CoM 5 cm ahead
    of the axle) flips over backwards within a second: a ``tipped`` event (its chassis
    beyond 60 deg from the vertical), once."""
    d = dict(WHEELED, phases=[{"kind": "straight", "speed_m_s": 1.0, "duration_s": 3.0}])
    r = Simulation(scenario_from_dict(d), ramp_map(50.0)).run(log_every=10)
    (tip,) = r.events_of("tipped")
    assert tip.rover == "solo" and tip.t_s < 1.0 and tip.value > math.radians(60.0)


@pytest.mark.slow
def test_the_wheeled_paper_mission_over_the_hills():
    """experiments/slopes/wheeled.toml: three diff-drive rovers on the hills as a
    heightfield, the followers with the slope estimator. Nobody tips (tilt below 20 deg
    at the end; the steepest bump is 15 deg), nobody touches an obstacle, and after the
    rendezvous, outside the step switch, the formation error stays below 5 % (measured
    3.61 %, as the convoy climbs the 15 deg hill)."""
    from rover_mj.paths import experiments_dir
    from rover_mj.scenario import load_scenario

    sim = Simulation(load_scenario(experiments_dir() / "slopes" / "wheeled.toml"))
    r = sim.run(log_every=10)
    assert sim.loop.python_steps == 0
    assert not r.events_of("tipped") and not r.events_of("collision")
    assert r.z_m.max() > 1.0  # (it did drive over the 1.1 m convoy hill)
    from rover_mj.metrics import step_switch_phases

    keep = (r.phase > 0) & ~np.isin(r.phase, step_switch_phases(sim.sc))
    assert r.formation_error[keep].max() < 0.05
    assert np.degrees(sim.plant.tilt_rad()).max() < 20.0


def piecewise_run(psi_deg: float):
    """Heading psi: the follower's lane on a 5 deg cross-slope from the start; a difficult
    patch (mu 0.15, beta 0.1 s/m) under its lane from 41 m on; everyone climbing 5 deg from
    81 m on. Grades and friction are constant between those changes. Every step logged."""
    p = math.radians(psi_deg)
    s, right = np.array([math.cos(p), math.sin(p)]), np.array([math.sin(p), -math.cos(p)])
    left_deg = math.degrees(math.atan2(-right[1], -right[0]))
    tm = terrain_from_dict({
        "default": GROUND,
        "zones": [{"name": "patch", "kind": "difficult", "mu": 0.15, "beta_s_per_m": 0.1,
                   "shape": "rectangle", "center_m": (2.5 * right + 540.0 * s).tolist(),
                   "size_m": [1000.0, 3.0], "angle_deg": psi_deg}],
        "elevation": {"ramps": [
            {"name": "lane", "start_m": (4.0 * right).tolist(), "uphill_deg": left_deg,
             "length_m": 3.0, "grade_deg": 5.0},
            {"name": "climb", "start_m": (80.0 * s).tolist(), "uphill_deg": psi_deg,
             "length_m": 1000.0, "grade_deg": 5.0}]}})
    d = {"rovers": [{"name": "leader", "start_heading_deg": psi_deg},
                    {"name": "f1", "start_xy_m": (2.5 * right).tolist(),
                     "start_heading_deg": psi_deg, "estimate_slope": True}],
         "phases": [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 120.0}]}
    return Simulation(scenario_from_dict(d), tm).run(log_every=1), tm


@pytest.mark.parametrize("psi_deg", [30.0, 60.0])
def test_theorem1_with_the_estimator_on_piecewise_constant_grades_and_friction(psi_deg):
    """No saturation. V_n (with the estimator's term, docs/slopes.md S3) never rises on the
    steps between changes: by at most 1e-12 (round-off) except in the 20 ms after a change,
    where the law still acts on the observation before it (a one-step lag; measured rises
    there up to 4e-8, of V ~ 0.013). The error is below 0.1 % from 30 s after each change
    (measured 5e-12)."""
    r, tm = piecewise_run(psi_deg)
    assert not r.saturated[:, 1].any()
    _, grad = tm.elevation.at(r.xy_m.reshape(-1, 2))
    key = np.round(grad, 9).reshape(r.t_s.size, -1)
    change = np.flatnonzero(np.any(np.diff(key, axis=0) != 0, axis=1)
                            | np.any(np.diff(r.zone, axis=0) != 0, axis=1))
    assert r.t_s[change] == pytest.approx([41.0, 81.0], abs=0.05)  # the two changes
    d_v = np.diff(r.lyapunov[:, 0])
    ok = r.t_s[:-1] > 5.0  # (past the start's speed ramp)
    for c in change:
        ok[c:c + 20] = False
    assert d_v[ok].max() <= 1e-12
    for t_c in r.t_s[change]:
        w = (r.t_s > t_c + 30.0) & (r.t_s < t_c + 40.0)
        assert r.formation_error[w].max() < 1e-3


def test_the_leader_pi_integrates_a_grade_away():
    """A lone leader at 1 m/s meets a 5 deg climb. Its speed dips by less than the P-term's
    estimate g sin(theta) / k_P = 1.0 cm/s (measured 0.87 cm/s, 94 ms in: the integral
    already acts), the dip decays with the PI's slow pole, s^2 + k_P s + k_I = 0 ->
    -2.14 /s, 1/e in 0.467 s (measured 0.505 s, within 15 %), and the speed error then goes
    to 0 (below 1e-9 m/s): the integral carries the grade."""
    tm = terrain_from_dict({"default": GROUND, "elevation": {"ramps": [{
        "name": "climb", "start_m": [20.0, 0.0], "uphill_deg": 0.0, "length_m": 1000.0,
        "grade_deg": 5.0}]}})
    d = {"rovers": [{"name": "solo", "start_heading_deg": 0.0}],
         "phases": [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 40.0}]}
    r = Simulation(scenario_from_dict(d), tm).run()
    v = r.v_m_s[:, 0, 0]
    i0 = int(np.flatnonzero(r.xy_m[:, 0, 0] >= 20.0)[0])
    err = 1.0 - v[i0:i0 + 5000]
    dip, j = float(err.max()), int(np.argmax(err))
    estimate = G * math.sin(math.radians(5.0)) / 32.0
    assert 0.5 * estimate < dip < estimate
    k_p, k_i = 32.0, 64.0
    slow = (k_p - math.sqrt(k_p * k_p - 4.0 * k_i)) / 2.0  # 2.14 /s
    t_e = r.t_s[i0 + j + int(np.flatnonzero(err[j:] < dip / math.e)[0])] - r.t_s[i0 + j]
    assert t_e == pytest.approx(1.0 / slow, rel=0.15)
    assert abs(1.0 - v[-1]) < 1e-9


def test_fleets_on_hills_in_a_batch():
    """Point-mass fleets on one elevation map share a world and stay bit-identical to their
    runs alone; a fleet on other hills gets its own world; wheeled fleets on a map with
    elevation run alone (each heightfield is sized by its own mission)."""
    from rover_mj.batch import BatchSimulation, batch_groups
    from rover_mj.record import FIELD_NAMES

    tm_a, tm_b = lane_map(5.0, 45.0), lane_map(8.0, 45.0)
    scs = [scenario_from_dict({
        "rovers": [{"name": "leader", "start_heading_deg": 45.0},
                   {"name": "f1", "start_xy_m": [1.77, -1.77], "start_heading_deg": 45.0,
                    "estimate_slope": est}],
        "phases": [{"kind": "straight", "speed_m_s": 1.0, "duration_s": 8.0}]})
        for est in (False, True)]
    jobs = [(scs[0], tm_a), (scs[1], tm_a), (scs[1], tm_b)]
    assert batch_groups(jobs) == [[0, 1], [2]]
    alone = [Simulation(sc, tm).run() for sc, tm in jobs[:2]]
    batch = BatchSimulation(jobs[:2]).run()
    for a, b in zip(alone, batch, strict=True):
        for name in FIELD_NAMES:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    wheeled = scenario_from_dict(dict(WHEELED, phases=[{"kind": "straight", "duration_s": 1.0,
                                                        "speed_m_s": 0.5}]))
    assert batch_groups([(wheeled, tm_a), (wheeled, tm_a)]) == [[0], [1]]


def test_ramps_that_add_up_beyond_the_grade_limit_are_refused(tmp_path):
    """Two 50 deg ramps on the same strip add up to 67 deg: refused, with where; a ridge of
    the same two ramps one after the other is fine. A .npy that is a directory, or whose
    heights are beyond +-1e9 m, is refused naming it."""
    ramp = {"name": "a", "start_m": [0.0, 0.0], "uphill_deg": 0.0, "length_m": 5.0,
            "grade_deg": 50.0}
    with pytest.raises(InputError, match="add up to a 6") as info:
        terrain_from_dict({"default": GROUND, "elevation": {"ramps": [
            ramp, dict(ramp, name="b", uphill_deg=30.0)]}}, source="m.toml")
    assert info.value.key == "elevation"
    terrain_from_dict({"default": GROUND, "elevation": {"ramps": [
        ramp, dict(ramp, name="b", start_m=[5.0, 0.0], grade_deg=-50.0)]}})
    (tmp_path / "d.npy").mkdir()
    np.save(tmp_path / "huge.npy", np.array([[0.0, 1e12], [0.0, 0.0]]))
    for name, words in (("d.npy", "not a regular file"), ("huge.npy", "within")):
        (tmp_path / "map.toml").write_text(
            '[default]\nname = "g"\nkind = "easy"\nmu = 0.1\nbeta_s_per_m = 0.07\n'
            f'[elevation]\ngrid_file = "{name}"\ncell_m = 1.0\n')
        with pytest.raises(InputError, match=words) as info:
            load_terrain_map(tmp_path / "map.toml")
        assert info.value.key == "elevation.grid_file" and name in str(info.value)


def test_an_external_rover_drives_on_the_heightfield_too():
    """A user's own MJCF (the tendon car fixture, model external_diff_drive) on a 5 deg
    heightfield: it starts tilted with the grade, holds its commanded 0.3 m/s (horizontal,
    as the leader's PI controls it) up it, within 1 %, and does not tip."""
    from pathlib import Path

    car = str(Path(__file__).parent / "fixtures" / "tendon_car.xml")
    d = {"rovers": [{"name": "car", "model": "external_diff_drive", "external": {"file": car},
                     "start_heading_deg": 0.0, "f_max_n": 45.0, "mass_kg": 30.0}],
         "phases": [{"kind": "straight", "speed_m_s": 0.3, "duration_s": 10.0}]}
    sim = Simulation(scenario_from_dict(d), ramp_map(5.0))
    r = sim.run(log_every=10)
    assert np.hypot(*r.v_m_s[-1, 0]) == pytest.approx(0.3, rel=0.01)
    assert math.degrees(sim.plant.tilt_rad()[0]) == pytest.approx(5.0, abs=0.2)
    assert not r.events_of("tipped")
