"""Route missions (docs/routes.md): the leader follows geometry, the phases end on it.

Closed forms: line-of-sight convergence to a line, the turn rate v / R on an arc (also at
half speed under the speed rule), phases that end on a distance within one step's travel,
the route version of the paper mission on the timed one's trace; bad routes refused.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

from rover_mj.errors import InputError
from rover_mj.paths import experiments_dir
from rover_mj.route import RouteWarning, plan_route, route_reference
from rover_mj.scenario import load_scenario, scenario_from_dict
from rover_mj.sim import Simulation

TIMED = experiments_dir() / "paper_mission" / "scenario.toml"
ROUTE = experiments_dir() / "paper_mission_path" / "scenario.toml"
DT = 0.001


def lone(phases: list[dict], start=(0.0, 0.0), heading_deg: float = 0.0, **extra) -> dict:
    """A leader alone on uniform terrain (the paper's easy ground)."""
    return {"rovers": [{"name": "leader", "start_xy_m": list(start),
                        "start_heading_deg": heading_deg}], "phases": phases, **extra}


def run(d: dict):
    sc = scenario_from_dict(d)
    return sc, Simulation(sc).run()


# -- the guidance law's closed form ------------------------------------------------------
def los_arc_length(e: np.ndarray, e0: float, delta: float) -> np.ndarray:
    """Line-of-sight on a line: the leader's velocity points atan(e / Delta) back towards the
    line, so along the route (ds/dt = v cos) and across it (de/dt = -v sin) de/ds = -e /
    Delta: e = e0 exp(-s / Delta), whatever the speed. The arc length at which it is e."""
    return delta * np.log(e0 / e)


def test_leader_converges_to_a_line_as_line_of_sight_predicts():
    """A 1 m lateral start offset on a straight leg: the cross-track error against the arc
    length follows the kinematic closed form of the guidance law (in time, de/dt = -v e /
    sqrt(Delta^2 + e^2): the approach is never faster than v). The velocity loop lags the
    heading command (the PI's closed loop, poles at -2.1 and -29.9 1/s, with its zero at -2:
    a 1/29.9 = 33 ms lag): 33 mm of travel at 1 m/s, so a tolerance of 0.05 m in s (1.5x;
    measured: 26 mm at 1 % of e0)."""
    delta, e0 = 2.0, 1.0
    sc, res = run(lone([{"kind": "straight", "speed_m_s": 1.0, "distance_m": 30.0}],
                       start=(0.0, e0), guidance={"lookahead_m": delta},
                       path={"waypoints_m": [[0.0, 0.0], [40.0, 0.0]]}))
    e, s = res.cross_track_m, res.route_s_m
    assert e[1] == pytest.approx(e0, abs=1e-9)
    for level in (0.8, 0.5, 0.2, 0.1, 0.05):
        assert (e <= level * e0).any()
        i = int(np.argmax(e <= level * e0))  # first row at or below this error
        predicted = float(los_arc_length(np.array([level * e0]), e0, delta)[0])
        assert s[i] == pytest.approx(predicted, abs=0.05), level
    # monotone approach, no overshoot beyond 1 mm, and on the line at the end
    assert e.min() > -1e-3
    assert abs(e[-1]) < 1e-3


@pytest.mark.parametrize("direction", ["left", "right"])
def test_turn_rate_on_an_arc_is_v_over_r(direction):
    """On a 10 m arc at 1 m/s: omega_0 = v / R within 1 % in steady state, and the leader
    within 5 cm of the arc (the cross-track error) there and on the straight before."""
    r_m = 10.0
    sign = 1.0 if direction == "left" else -1.0
    sc, res = run(lone([{"kind": "straight", "speed_m_s": 1.0, "distance_m": 5.0},
                        {"kind": "turn", "turn_radius_m": r_m, "turn_direction": direction,
                         "distance_m": 20.0},
                        {"kind": "stop", "duration_s": 3.0}]))
    speed = np.hypot(res.v_m_s[:, 0, 0], res.v_m_s[:, 0, 1])
    steady = (res.route_s_m > 5.0 + 3.0) & (res.route_s_m < 24.0)  # 3 m past the joint
    assert steady.sum() > 10000
    ratio = res.omega_0_rad_s[steady] * r_m / speed[steady]
    assert np.all(np.abs(ratio - sign) < 0.01)
    moving = (res.route_s_m > 2.5) & (res.route_s_m < 24.0)  # after the speed ramp
    assert np.abs(res.cross_track_m[moving]).max() < 0.05


@pytest.fixture(scope="module")
def paper_route():
    sc = load_scenario(ROUTE)
    return sc, Simulation(sc).run()


def test_radius_kept_at_half_speed_under_adaptation(paper_route):
    """The paper mission's route: in the 10 m turn, once follower 1's signal has halved the
    speed (Eq. 71), the leader's turn rate is still its speed over 10 m, within 1 %."""
    sc, res = paper_route
    on = [e.t_s for e in res.events if e.kind == "saturation_reported"
          and e.rover == "follower1"][0]
    turn_end = next(e.t_s for e in res.events if e.text.startswith("phase 3:"))
    w = (res.t_s > on + 4.0) & (res.t_s < turn_end - 1.0)  # the speed factor settled
    assert w.sum() > 5000
    assert np.median(res.v_cmd_m_s[w]) == pytest.approx(0.5, rel=0.02)  # half speed
    speed = np.hypot(res.v_m_s[w, 0, 0], res.v_m_s[w, 0, 1])
    assert np.all(np.abs(-res.omega_0_rad_s[w] * 10.0 / speed - 1.0) < 0.01)


def test_phases_end_within_one_step_of_their_distance(paper_route):
    """Each phase that ends on the route ends at the first step whose reference reached its
    end: at most one step's travel past it."""
    sc, res = paper_route
    plan = plan_route(sc)
    starts = {int(e.text.split(":")[0].split()[1]): e.t_s for e in res.events
              if e.kind == "phase_start"}
    checked = 0
    for k, end in enumerate(plan.end_s):
        if not math.isfinite(end) or k + 1 not in starts:
            continue
        i = int(np.searchsorted(res.t_s, starts[k + 1] - 1e-9))  # the step the next begins
        s_seen = res.route_s_m[i - 1]  # the reference the due test saw
        assert s_seen >= end and res.route_s_m[i - 2] < end, k
        step_travel = np.hypot(*res.v_m_s[i - 1, 0]) * DT
        assert s_seen - end <= step_travel * 1.01 + 1e-12, (k, s_seen - end, step_travel)
        checked += 1
    assert checked >= 9


@pytest.mark.slow
def test_route_version_lies_on_the_timed_trace(paper_route):
    """At nominal terrain the route version's leader trace lies within 0.2 m of the timed
    mission's (both ways), and the leader stays within 5 cm of its route after the start."""
    _, res = paper_route
    timed = Simulation(load_scenario(TIMED)).run(log_every=10)
    a, b = res.xy_m[::10, 0], timed.xy_m[:, 0]

    def farthest(p, q):
        return max(float(np.hypot(p[i:i + 500, None, 0] - q[None, :, 0],
                                  p[i:i + 500, None, 1] - q[None, :, 1]).min(axis=1).max())
                   for i in range(0, len(p), 500))
    assert farthest(a, b) < 0.2 and farthest(b, a) < 0.2
    moving = res.route_s_m > 1.0
    assert np.abs(res.cross_track_m[moving]).max() < 0.05


def test_goto_turns_towards_the_waypoint_and_arrives():
    """A goto 90 degrees off the heading: a 5 m arc towards it, then the line; the phase ends
    once the leader is within the tolerance, and the leader passed that close."""
    wp, tol = (20.0, 20.0), 0.2
    sc, res = run(lone([{"kind": "straight", "speed_m_s": 1.0, "goto_xy_m": list(wp),
                         "turn_radius_m": 5.0, "tolerance_m": tol},
                        {"kind": "stop", "duration_s": 3.0}]))
    plan = plan_route(sc)
    assert plan.pieces[0, 3] == pytest.approx(1 / 5.0)  # turns left, towards the waypoint
    t_stop = next(e.t_s for e in res.events if e.text.startswith("phase 1:"))
    i = int(np.searchsorted(res.t_s, t_stop - 1e-9))
    d = np.hypot(res.xy_m[:i + 1, 0, 0] - wp[0], res.xy_m[:i + 1, 0, 1] - wp[1])
    assert d[i - 1] <= tol and (d[:i - 1] > tol).all()
    moving = (res.route_s_m > 2.5) & (res.t_s < t_stop)
    assert np.abs(res.cross_track_m[moving]).max() < 0.05


def test_path_table_with_corners_and_anchored_phases():
    """A [path] of three legs with 6 m corners, a convoy... here a lone leader: the corner
    arcs turn at v / R (1 %), the phases anchored by at_m begin there (one step), the last
    moving phase ends at the route's end and the leader stops."""
    d = lone([{"kind": "straight", "speed_m_s": 1.0},
              {"kind": "straight", "speed_m_s": 0.6, "at_m": 25.0},
              {"kind": "stop", "duration_s": 4.0}],
             path={"waypoints_m": [[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]],
                   "corner_radius_m": 6.0})
    sc, res = run(d)
    plan = plan_route(sc)
    quarter = 6.0 * math.pi / 2
    assert plan.length_m == pytest.approx(60.0 - 4 * 6.0 + 2 * quarter)
    t1 = next(e.t_s for e in res.events if e.text.startswith("phase 1:"))
    i = int(np.searchsorted(res.t_s, t1 - 1e-9))
    assert 25.0 <= res.route_s_m[i - 1] <= 25.0 + 1.01 * np.hypot(*res.v_m_s[i - 1, 0]) * DT
    speed = np.hypot(res.v_m_s[:, 0, 0], res.v_m_s[:, 0, 1])
    for a in (14.0 + 2.0, 14.0 + quarter + 8.0 + 2.0):  # inside each corner arc, 2 m in
        w = (res.route_s_m > a) & (res.route_s_m < a + quarter - 4.0)
        assert w.sum() > 1000
        assert np.all(np.abs(res.omega_0_rad_s[w] * 6.0 / speed[w] - 1.0) < 0.01)
    assert speed[-1] < 1e-3
    t2 = next(e.t_s for e in res.events if e.text.startswith("phase 2:"))
    j = int(np.searchsorted(res.t_s, t2 - 1e-9))
    assert res.route_s_m[j - 1] >= plan.length_m


def test_timed_phases_mix_with_route_phases():
    """A timed straight between two distance legs ends on its clock, and the route goes on:
    the next leg ends at its planned arc length."""
    sc, res = run(lone([{"kind": "straight", "speed_m_s": 1.0, "distance_m": 5.0},
                        {"kind": "straight", "duration_s": 4.0},
                        {"kind": "turn", "turn_radius_m": 8.0, "distance_m": 6.0},
                        {"kind": "stop", "duration_s": 2.0}]))
    plan = plan_route(sc)
    starts = [e.t_s for e in res.events if e.kind == "phase_start"]
    assert starts[2] - starts[1] == pytest.approx(4.0, abs=DT)
    assert plan.end_s[1] == math.inf and plan.end_s[2] == pytest.approx(5.0 + 4.0 + 6.0)
    i = int(np.searchsorted(res.t_s, starts[3] - 1e-9))
    assert res.route_s_m[i - 1] == pytest.approx(15.0, abs=2 * DT)


def test_goto_turning_right_and_a_switch_that_keeps_the_arc():
    """A goto whose waypoint lies to the right turns right; a switch after a turn keeps its
    curvature (the same radius, at a new speed too)."""
    sc = scenario_from_dict(lone([{"kind": "straight", "speed_m_s": 1.0, "goto_xy_m": [20.0, -20.0],
                                   "turn_radius_m": 6.0},
                                  {"kind": "switch", "distance_m": 5.0,
                                   "formation": {"shape": "line"}},
                                  {"kind": "turn", "turn_radius_m": 8.0, "distance_m": 4.0},
                                  {"kind": "switch", "speed_m_s": 0.5, "distance_m": 4.0,
                                   "formation": {"shape": "line"}}]))
    pc = plan_route(sc).pieces
    assert pc[0, 3] == pytest.approx(-1 / 6.0)  # right, towards the waypoint
    line_end = pc[1]  # the line to the waypoint: ends on it
    x, y, _ = __import__("rover_mj.route", fromlist=["piece_end"]).piece_end(
        line_end, line_end[5] - line_end[4])
    assert (x, y) == pytest.approx((20.0, -20.0), abs=1e-9)
    assert pc[2, 3] == 0.0  # the switch continues the line ...
    assert pc[3, 3] == pytest.approx(1 / 8.0) and pc[4, 3] == pytest.approx(1 / 8.0)  # ... the arc


def test_clock_missions_do_not_touch_the_route_columns():
    sc, res = run(lone([{"kind": "straight", "speed_m_s": 1.0, "duration_s": 3.0}]))
    assert not np.any(res.route_s_m) and not np.any(res.cross_track_m)


@pytest.mark.parametrize("u", [-0.6, -0.5, -0.3, -0.1, 0.0, 0.1, 0.25, 0.45, 0.5, 0.7])
def test_route_reference_blends_curvature_with_a_centred_smoothstep(u):
    """Line (5 m) -> left arc of 4 m (5 m) -> line: at arc length s = joint + u, with a 1 m
    blend, the curvature is kappa H(u) and the heading kappa G(u) (H the smoothstep over
    [-0.5, 0.5] m, G its integral), on the line -> arc joint (a jump of +1/4) and on the arc
    -> line joint (a jump of -1/4, on the piece before and after the joint)."""
    sc = scenario_from_dict(lone([{"kind": "straight", "speed_m_s": 1.0, "distance_m": 5.0},
                                  {"kind": "turn", "turn_radius_m": 4.0, "distance_m": 5.0},
                                  {"kind": "straight", "distance_m": 5.0}]))
    pc = plan_route(sc).pieces
    n, k = pc.shape[0], 0.25

    def h(x):  # the smoothstep over [-0.5, 0.5] and its integral from -inf
        y = min(1.0, max(0.0, x + 0.5))
        return y * y * (3 - 2 * y), (y**3 - y**4 / 2) if y < 1.0 else x

    for joint, jump, base in ((5.0, k, 0.0), (10.0, -k, k)):
        s = joint + u
        i = int(np.searchsorted(pc[:, 4], s, side="right") - 1)  # the piece s lies on
        x, y, _ = __import__("rover_mj.route", fromlist=["piece_end"]).piece_end(pc[i], s - pc[i, 4])
        _, s_got, e, psi, kap = route_reference(pc, n, i, s, x, y, 1.0)
        hh, gg = h(u)
        psi_joint = 0.0 if joint == 5.0 else 5.0 * k  # heading at the joint
        assert s_got == pytest.approx(s, abs=1e-12) and abs(e) < 1e-12
        assert kap == pytest.approx(base + jump * hh, abs=1e-12)
        assert psi == pytest.approx(psi_joint + base * u + jump * gg, abs=1e-12)


def test_clearance_against_closed_forms():
    """Distance from a rover's hull to a square and a circle, outside and inside."""
    from rover_mj.terrain import terrain_from_dict

    tm = terrain_from_dict({
        "default": {"name": "plain", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
        "zones": [{"name": "box", "kind": "obstacle", "shape": "polygon",
                   "vertices_m": [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.0, 0.0]],
                   "height_m": 1.0},
                  {"name": "rock", "kind": "obstacle", "shape": "circle", "center_m": [10.0, 0.0],
                   "radius_m": 1.0},
                  {"name": "sand", "kind": "difficult", "shape": "circle",
                   "center_m": [3.0, 1.0], "radius_m": 0.5, "mu": 0.3, "beta_s_per_m": 0.1}]})
    xy = np.array([[[3.0, 1.0], [1.0, 1.5], [3.0, 3.0], [12.5, 0.0]]])  # (T=1, N=4, 2)
    c, near = tm.clearance_m(xy, np.full(4, 0.25))
    assert c[0] == pytest.approx([1.0 - 0.25, -0.5 - 0.25, math.sqrt(2) - 0.25, 1.5 - 0.25])
    assert near[0].tolist() == [0, 0, 0, 1]  # the difficult patch is no obstacle
    none = terrain_from_dict({"default": {"name": "plain", "kind": "easy", "mu": 0.1,
                                          "beta_s_per_m": 0.07}})
    c, near = none.clearance_m(xy, np.zeros(4))
    assert np.isinf(c).all() and (near == -1).all()


def test_route_paper_mission_reports_clearance(paper_route):
    from rover_mj.metrics import clearance
    from rover_mj.sim import terrain_of

    sc, res = paper_route
    out = clearance(res, sc, terrain_of(sc))
    assert 0.2 < out["min_clearance_m"] < 5.0  # 20 cm at least (the timed mission's bound)
    assert set(out["per_rover"]) == set(res.names)


# -- bad routes ---------------------------------------------------------------------------
FLEET = [{"name": "leader", "start_xy_m": [0.0, 0.0], "start_heading_deg": 0.0},
         {"name": "f1", "start_xy_m": [0.0, -2.5], "start_heading_deg": 0.0},
         {"name": "f2", "start_xy_m": [0.0, -5.0], "start_heading_deg": 0.0}]
GO = {"kind": "straight", "speed_m_s": 1.0}
BAD = {
    "one waypoint": ({"path": {"waypoints_m": [[0.0, 0.0]]}, "phases": [GO]},
                     "path.waypoints_m", "at least two"),
    "equal points": ({"path": {"waypoints_m": [[0.0, 0.0], [5.0, 0.0], [5.0, 0.0]]},
                      "phases": [GO]}, "path.waypoints_m[2]", "equals"),
    "radius 0": ({"path": {"waypoints_m": [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]},
                  "phases": [GO]}, "path.corner_radius_m", "radius > 0"),
    "radius too large": ({"path": {"waypoints_m": [[0.0, 0.0], [10.0, 0.0], [10.0, 4.0]],
                                   "corner_radius_m": 6.0}, "phases": [GO]},
                         "path.corner_radius_m", "too large"),
    "radii count": ({"path": {"waypoints_m": [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]],
                              "corner_radii_m": [3.0, 3.0]}, "phases": [GO]},
                    "path.corner_radii_m", "one radius per interior"),
    "both radii": ({"path": {"waypoints_m": [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]],
                             "corner_radius_m": 9.0, "corner_radii_m": [4.0]}, "phases": [GO]},
                   "path.corner_radius_m", "not both"),  # (corner_radii_m won, silently)
    "at_m past the end": ({"path": {"waypoints_m": [[0.0, 0.0], [10.0, 0.0]]},
                           "phases": [GO, {"kind": "stop", "at_m": 12.0}]},
                          "phases[1].at_m", "past the route's end"),
    "at_m out of order": ({"phases": [GO | {"distance_m": 5.0}, {"kind": "straight"},
                                      {"kind": "straight", "at_m": 3.0}]},
                          "phases[2].at_m", "must not decrease"),
    "two ends": ({"phases": [GO | {"distance_m": 5.0}, {"kind": "stop", "at_m": 8.0}]},
                 "phases[0]", "ends one way"),
    "goto tolerance": ({"phases": [GO | {"goto_xy_m": [10.0, 0.0], "tolerance_m": 0.0}]},
                       "phases[0].tolerance_m", "never arrive"),
    "goto inside the turn": ({"phases": [GO | {"goto_xy_m": [0.0, 3.0], "turn_radius_m": 5.0}]},
                             "phases[0].goto_xy_m", "inside the 5 m turn circle"),
    "goto without radius": ({"phases": [GO | {"goto_xy_m": [0.0, 10.0]}]},
                            "phases[0].turn_radius_m", "deg off the route's heading"),
    "no speed": ({"phases": [{"kind": "straight", "distance_m": 5.0}]},
                 "phases[0].speed_m_s", "never end"),
    "turn on a path": ({"path": {"waypoints_m": [[0.0, 0.0], [10.0, 0.0]]},
                        "phases": [GO | {"kind": "turn", "turn_radius_m": 4.0}]},
                       "phases[0].turn_radius_m", "[path] table gives"),
    "at_m after a stop": ({"phases": [GO | {"distance_m": 5.0}, {"kind": "stop",
                                                                  "duration_s": 1.0},
                                      {"kind": "straight", "at_m": 9.0}]},
                          "phases[2].at_m", "must move"),
    # a line of three at 2.5 m spacing cannot turn right on a 4 m corner (the outer... the
    # inner slot at 5 m would move backwards): the corner is named
    # a lone leader (30 kg, 45 N) can turn on 3 m at 1 m/s (21 N), not at 2 m/s (48 N > 90 %
    # of 45 N): slowing from 2 m/s at 0.5 m/s^2 it would enter the arc at 2 m/s
    "entering an arc too fast": ({"rovers": FLEET[:1],
                                  "phases": [GO | {"speed_m_s": 2.0, "distance_m": 6.0},
                                             {"kind": "turn", "speed_m_s": 1.0,
                                              "turn_radius_m": 3.0, "distance_m": 3.0}]},
                                 "phases[1]", "at 2.00 m/s"),
    "path far from the leader": ({"path": {"waypoints_m": [[5.0, 5.0], [20.0, 5.0]]},
                                  "phases": [GO]}, "path.waypoints_m[0]", "skipping phases"),
    "tolerance without a goto": ({"phases": [GO | {"distance_m": 5.0, "tolerance_m": 0.2}]},
                                 "phases[0].tolerance_m", "only a goto"),
    "negative radius on a straight path": ({"path": {"waypoints_m": [[0.0, 0.0], [5.0, 0.0],
                                                                     [10.0, 0.0]],
                                                     "corner_radius_m": -5.0}, "phases": [GO]},
                                           "path.corner_radius_m", ">= 0"),
    "route too long": ({"phases": [GO | {"distance_m": 2e6}]}, "phases", "more than 1e+06 m"),
    "corner too tight": ({"path": {"waypoints_m": [[0.0, 0.0], [20.0, 0.0], [20.0, -20.0]],
                                   "corner_radius_m": 4.0}, "phases": [GO]},
                         "phases[0] (path corner at waypoint 1 [20.0, 0.0] (radius 4 m))",
                         "infeasible"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_routes_are_refused_naming_the_key(case):
    body, key, words = BAD[case]
    with pytest.raises(InputError) as info:
        scenario_from_dict({"rovers": FLEET, **body}, source="route.toml")
    assert info.value.key == key, str(info.value)
    assert words in str(info.value)
    assert "\n" not in str(info.value)


def test_cli_refuses_a_bad_route_in_one_line(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[[rovers]]\nname = "leader"\n[path]\nwaypoints_m = [[0.0, 0.0]]\n'
                 '[[phases]]\nkind = "straight"\nspeed_m_s = 1.0\n')
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "rover_mj", "run", str(f), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "path.waypoints_m" in p.stderr and str(f) in p.stderr
    assert not out.exists()


def test_a_route_off_the_map_warns(tmp_path):
    (tmp_path / "terrain.toml").write_text(
        '[default]\nname = "plain"\nkind = "easy"\nmu = 0.1\nbeta_s_per_m = 0.07\n'
        '[[zones]]\nname = "patch"\nkind = "difficult"\nshape = "circle"\n'
        'center_m = [5.0, 0.0]\nradius_m = 2.0\nmu = 0.2\nbeta_s_per_m = 0.1\n')
    d = lone([{"kind": "straight", "speed_m_s": 1.0, "distance_m": 40.0}],
             terrain_map="terrain.toml")
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        scenario_from_dict(d, source=str(tmp_path / "s.toml"))
    texts = [str(w.message) for w in got if issubclass(w.category, RouteWarning)]
    assert texts and "leaves the terrain map's zones" in texts[0]
