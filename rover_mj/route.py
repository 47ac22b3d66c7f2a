"""Routes: the leader's path as lines and arcs, and the guidance that keeps it on them.

A *route mission* (docs/routes.md) gives the leader geometry instead of a clock: its phases
end on a distance along the route (``distance_m``), a heading reached on an arc, a waypoint
(``goto_xy_m``) or the next phase's anchor (``at_m``), or the whole route is one ``[path]``
table of waypoints with corner radii. :func:`plan_route` lays the route out at load, from
the leader's start pose, as a table of pieces; the mission loop then follows it:

- the reference s is the leader's projection on the route, never going back;
- psi_0d = psi_ff(s) - atan(e / Delta): line-of-sight guidance on the cross-track error e
  (> 0: left of the route) with lookahead Delta (:func:`route_reference`);
- omega_0d = v_0d kappa_ff(s): the turn rate follows the speed, so a fleet slowed by the
  speed rule (Eqs. 69-71) keeps the radius;
- psi_ff and kappa_ff are the route's heading and curvature with each curvature jump
  blended over ``guidance.curvature_ramp_m`` (a C1 smoothstep in arc length, centred on
  the joint), as the command shaper blends a turn rate over ``turn_ramp_s``.

No mujoco here: the module sits beside rover_mj.mission.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError, InputWarning
from .laws._jit import njit_hot
from .scenario_types import Phase, Scenario, phase_motion

#: columns of a piece row: start pose (x0, y0, psi0), signed curvature kappa (1/m, > 0 to
#: the left), arc length at its start and end (m)
X0, Y0, PSI0, KAPPA, S0, S1 = range(6)
PIECE_COLS = 6
#: a curvature below this is a straight line (1/m)
STRAIGHT_KAPPA = 1e-12
#: a route mission without duration_s runs until its mission ends, at most this many times
#: its nominal time (the speed rule may slow it down: docs/routes.md)
ROUTE_TIME_MARGIN = 3.0
#: a goto's arrival tolerance when the phase gives none (m)
GOTO_TOLERANCE_M = 0.1
#: the longest route accepted (m): beyond it float64 arc lengths lose the millimetres
#: a phase end is measured in, and the run would be years long
MAX_ROUTE_M = 1e6
#: phases that move the leader along the route
MOVING = ("straight", "turn", "switch", "convoy")


def is_route(sc: Scenario) -> bool:
    """Whether ``sc`` is a route mission: a [path] table, or a phase with a route end."""
    return sc.path is not None or any(
        p.distance_m is not None or p.at_m is not None or p.goto_xy_m is not None
        for p in sc.phases)


@dataclass(frozen=True)
class RoutePlan:
    """A route laid out: its pieces and where each phase ends on it.

    Attributes:
        pieces: (P, 6) piece rows (columns X0..S1); the last one is a straight extension
            to s = inf along the final heading.
        labels: per piece, the scenario key that drew it (for messages).
        phase_s: per phase, its nominal (start, end) arc length (m) at the mission speed.
        end_s: per phase, the arc length it ends at (m); inf for a phase that ends on time,
            on the rendezvous flags, or never (a final stop).
        goal: per phase, (x, y, tolerance) of a goto's waypoint (m), or None.
        length_m: the planned route's length (m), without the extension.
    """

    pieces: np.ndarray
    labels: tuple[str, ...]
    phase_s: tuple[tuple[float, float], ...]
    end_s: tuple[float, ...]
    goal: tuple[tuple[float, float, float] | None, ...]
    length_m: float

    def turn_cases(self, k: int, speed: float, speed_before: float, accel: float
                   ) -> list[tuple[str, float, float]]:
        """(label, kappa, v) of every curved piece phase k may run on, and the fastest speed
        v (m/s) it may run it at: its own ``speed``, or, slowing down from the phase before's
        ``speed_before`` at ``accel`` (m/s^2) from where it starts, the speed it enters the
        piece with. A phase after one that ends on the clock may start early: it may also
        run the rest of that phase's pieces."""
        a, b = self.phase_s[k]
        lo = self.phase_s[k - 1][0] if k > 0 and not math.isfinite(self.end_s[k - 1]) else a
        out = []
        for row, label in zip(self.pieces, self.labels, strict=True):
            if row[S0] < b and row[S1] > lo and abs(row[KAPPA]) > STRAIGHT_KAPPA:
                v = speed
                if speed_before > speed:
                    ds = max(0.0, row[S0] - a)
                    v = math.sqrt(max(speed**2, speed_before**2 - 2.0 * accel * ds))
                out.append((label, float(row[KAPPA]), v))
        return out


def piece_end(row: np.ndarray, length: float) -> tuple[float, float, float]:
    """Pose (x, y, psi) at ``length`` metres along a piece from its start."""
    x0, y0, psi0, kap = row[X0], row[Y0], row[PSI0], row[KAPPA]
    return _pose(x0, y0, psi0, kap, length)


@njit_hot
def _pose(x0: float, y0: float, psi0: float, kap: float, ds: float) -> tuple[float, float, float]:
    if abs(kap) <= STRAIGHT_KAPPA:
        return x0 + ds * math.cos(psi0), y0 + ds * math.sin(psi0), psi0
    psi = psi0 + kap * ds
    return (x0 + (math.sin(psi) - math.sin(psi0)) / kap,
            y0 - (math.cos(psi) - math.cos(psi0)) / kap, psi)


class _Builder:
    def __init__(self, x: float, y: float, psi: float) -> None:
        self.rows: list[list[float]] = []
        self.labels: list[str] = []
        self.pose = (x, y, psi)
        self.s = 0.0

    def add(self, kap: float, length: float, label: str) -> None:
        if not length > 0.0:
            return
        x, y, psi = self.pose
        self.rows.append([x, y, psi, kap, self.s, self.s + length])
        self.labels.append(label)
        self.pose = _pose(x, y, psi, kap, length)
        self.s += length

    def finish(self) -> tuple[np.ndarray, tuple[str, ...]]:
        x, y, psi = self.pose
        rows = self.rows + [[x, y, psi, 0.0, self.s, math.inf]]
        return np.array(rows, dtype=np.float64), tuple(self.labels) + ("(after the route)",)


def _turn_angle(psi: float, target: float, left: bool) -> float:
    """The angle (rad, in [0, 2 pi)) turned from heading psi to ``target`` turning left/right."""
    d = (target - psi) if left else (psi - target)
    return d % (2.0 * math.pi)


def _goto(b: _Builder, ph: Phase, f: str, key: str) -> float:
    """Lay a goto: an arc of turn_radius_m towards the waypoint, then the line to it."""
    x, y, psi = b.pose
    assert ph.goto_xy_m is not None
    wx, wy = ph.goto_xy_m
    where = [float(wx), float(wy)]
    dx, dy = wx - x, wy - y
    dist = math.hypot(dx, dy)
    if dist <= 1e-9:
        raise InputError(f, f"{key}.goto_xy_m", f"the route is already at {where}")
    bearing = math.atan2(dy, dx)
    off = math.remainder(bearing - psi, 2.0 * math.pi)  # heading change a line would need
    if abs(off) > 1e-9:
        if ph.turn_radius_m is None:
            raise InputError(f, f"{key}.turn_radius_m", (
                f"the waypoint {where} is {math.degrees(off):.1f} deg off the route's "
                "heading: give the radius of the turn towards it"))
        r = ph.turn_radius_m
        left = off > 0.0
        sgn = 1.0 if left else -1.0
        cx, cy = x - sgn * r * math.sin(psi), y + sgn * r * math.cos(psi)  # turn centre
        d = math.hypot(wx - cx, wy - cy)
        if not d > r:
            raise InputError(f, f"{key}.goto_xy_m", (
                f"the waypoint {where} lies inside the {r:g} m turn circle: "
                "unreachable on that radius"))
        alpha = math.atan2(wy - cy, wx - cx)
        phi0 = math.atan2(y - cy, x - cx)
        phi_t = alpha - sgn * math.acos(r / d)  # tangent point: the line from it meets W
        turn = ((phi_t - phi0) if left else (phi0 - phi_t)) % (2.0 * math.pi)
        b.add(sgn / r, r * turn, f"{key} (turn towards the waypoint)")
        x, y, psi = b.pose
        dist = math.hypot(wx - x, wy - y)
    b.add(0.0, dist, f"{key} (line to the waypoint)")
    b.pose = (wx, wy, b.pose[2])  # exactly on the waypoint (rounding)
    return b.s


def _phase_plan(sc: Scenario, b: _Builder | None, route_end: float) -> tuple[list, list, list]:
    """Per phase: nominal (start, end) arc length, fixed end (inf: time/flags) and goal."""
    f = sc.source
    motion = phase_motion(sc)
    phase_s: list[tuple[float, float]] = []
    end_s: list[float] = []
    goals: list[tuple[float, float, float] | None] = []
    s = 0.0
    n = len(sc.phases)
    for k, ph in enumerate(sc.phases):
        key = f"phases[{k}]"
        nxt = sc.phases[k + 1] if k + 1 < n else None
        nxt_at = nxt.at_m if nxt is not None else None
        if ph.at_m is not None and (k == 0 or sc.phases[k - 1].kind not in MOVING):
            raise InputError(f, f"{key}.at_m", "at_m ends the phase before, which must move "
                             "along the route (a rendezvous or stop stays where it is)")
        if ph.kind not in MOVING:
            for name in ("distance_m", "goto_xy_m"):
                if getattr(ph, name) is not None:
                    raise InputError(f, f"{key}.{name}", f"a {ph.kind} phase does not move")
            phase_s.append((s, s))
            end_s.append(math.inf)
            goals.append(None)
            continue
        speed, rate = motion[k]
        ends = [name for name, on in (("distance_m", ph.distance_m is not None),
                                      ("until_heading_deg", ph.until_heading_deg is not None),
                                      ("goto_xy_m", ph.goto_xy_m is not None),
                                      (f"phases[{k + 1}].at_m", nxt_at is not None)) if on]
        ladder = ph.kind == "switch" and ph.transition == "ladder"
        if ph.duration_s > 0 and not ladder:
            ends.append("duration_s")
        if len(ends) > 1:
            raise InputError(f, key, f"a phase ends one way: {' and '.join(ends)} both end it")
        start = s
        goal = None
        if ph.tolerance_m is not None and ph.goto_xy_m is None:
            raise InputError(f, f"{key}.tolerance_m", "only a goto (goto_xy_m) has a tolerance")
        if ph.distance_m is not None and not ph.distance_m > 0:
            raise InputError(f, f"{key}.distance_m", f"must be > 0, got {ph.distance_m}")
        if b is None:  # a [path] route: the phases only say where on it things happen
            for name in ("turn_rate_rad_s", "turn_radius_m", "until_heading_deg", "goto_xy_m"):
                if getattr(ph, name) is not None:
                    raise InputError(f, f"{key}.{name}", "the [path] table gives the route's "
                                     "geometry: its phases do not turn")
            if ph.kind == "turn":
                raise InputError(f, f"{key}.kind", "the [path] table gives the route's "
                                 "geometry: use straight (or convoy, switch) phases on it")
            if ph.distance_m is not None:
                s_end, fixed = s + ph.distance_m, True
            elif nxt_at is not None:
                s_end, fixed = nxt_at, True
            elif ph.duration_s > 0:  # on the clock (a ladder's too): planned at its speed
                s_end, fixed = s + speed * ph.duration_s, False
            else:
                s_end, fixed = route_end, True  # to the route's end
            length = s_end - s
        else:
            kap = 0.0
            tol = GOTO_TOLERANCE_M if ph.tolerance_m is None else ph.tolerance_m
            if ph.goto_xy_m is not None:
                if ph.kind == "turn":
                    raise InputError(f, f"{key}.goto_xy_m", "a goto is a straight or convoy "
                                     "phase (its turn_radius_m turns towards the waypoint)")
                if not tol > 0:
                    raise InputError(f, f"{key}.tolerance_m", f"must be > 0 (a goto would never "
                                     f"arrive), got {tol}")
                s_end = _goto(b, ph, f, key)
                if not speed > 0:
                    raise InputError(f, f"{key}.speed_m_s", "a goto at speed 0 never arrives")
                goal = (float(ph.goto_xy_m[0]), float(ph.goto_xy_m[1]), float(tol))
                phase_s.append((start, s_end))
                end_s.append(s_end)
                goals.append(goal)
                s = s_end
                continue
            if ph.kind == "switch":  # keeps the current motion: the last piece's curvature
                kap = b.rows[-1][KAPPA] if b.rows else 0.0
            elif ph.kind in ("turn", "convoy") and ph.turn_radius_m is not None:
                kap = (1.0 if ph.turn_direction == "left" else -1.0) / ph.turn_radius_m
            elif rate != 0.0:
                if not speed > 0:
                    raise InputError(f, f"{key}.turn_rate_rad_s", "on a route a turn rate needs "
                                     "a speed (its radius is v / omega): give turn_radius_m")
                kap = rate / speed
            fixed = True
            if ph.distance_m is not None:
                length = ph.distance_m
            elif ph.until_heading_deg is not None:
                left = kap > 0
                length = _turn_angle(b.pose[2], math.radians(ph.until_heading_deg), left) / abs(kap)
            elif nxt_at is not None:
                length = nxt_at - s
            else:  # ends on time: planned at the mission speed
                length, fixed = speed * ph.duration_s, False
        # (the checks of both kinds of route)
        if length < 0.0:
            raise InputError(f, f"phases[{k + 1}].at_m", (
                f"{nxt_at:g} m comes before {key} starts ({s:g} m along the route): "
                "at_m must not decrease"))
        if fixed and length > 0 and not speed > 0:
            raise InputError(f, f"{key}.speed_m_s", f"the phase has {length:g} m to go at "
                             "speed 0: it would never end")
        if b is None:
            if fixed and s_end > route_end + 1e-9:
                what = f"phases[{k + 1}].at_m" if nxt_at is not None and ph.distance_m is None \
                    else f"{key}.distance_m"
                raise InputError(f, what, f"ends at {s_end:g} m, past the route's end "
                                 f"({route_end:g} m)")
        else:
            b.add(kap, length, key)
            s_end = b.s
        phase_s.append((start, s_end))
        end_s.append(s_end if fixed else math.inf)
        goals.append(goal)
        s = s_end
    return phase_s, end_s, goals


def _path_pieces(sc: Scenario) -> _Builder:
    """Lines joined by tangent arcs through the [path] waypoints."""
    f = sc.source
    p = sc.path
    assert p is not None
    w = np.array(p.waypoints_m, dtype=np.float64).reshape(-1, 2)
    if len(w) < 2:
        raise InputError(f, "path.waypoints_m", f"a path needs at least two waypoints, got {len(w)}")
    if not np.isfinite(w).all():
        raise InputError(f, "path.waypoints_m", "waypoints must be finite")
    legs = np.diff(w, axis=0)
    length = np.hypot(legs[:, 0], legs[:, 1])
    for bad in np.flatnonzero(length <= 1e-9):
        i = int(bad)
        raise InputError(f, f"path.waypoints_m[{i + 1}]", f"equals the waypoint before it: "
                         f"{w[i + 1].tolist()}")
    m = len(w) - 2  # interior waypoints (corners)
    if p.corner_radii_m and p.corner_radius_m:
        raise InputError(f, "path.corner_radius_m", "give corner_radius_m (every corner) or "
                         "corner_radii_m (one per corner), not both")
    radii = p.corner_radii_m if p.corner_radii_m else (p.corner_radius_m,) * m
    if len(radii) != m:
        raise InputError(f, "path.corner_radii_m", f"one radius per interior waypoint ({m}), "
                         f"got {len(radii)}")
    heading = np.arctan2(legs[:, 1], legs[:, 0])
    turn = np.array([math.remainder(heading[i + 1] - heading[i], 2.0 * math.pi)
                     for i in range(m)])
    tangent = np.zeros(m + 2)  # tangent length at each waypoint (0 at the ends)
    for i in range(m):
        key = (f"path.corner_radii_m[{i}]" if p.corner_radii_m else "path.corner_radius_m")
        r = radii[i]
        if r < 0 or not math.isfinite(r):
            raise InputError(f, key, f"a corner radius must be >= 0 (m), got {r}")
        if abs(turn[i]) <= 1e-12:
            continue
        if abs(turn[i]) >= math.pi - 1e-6:
            raise InputError(f, f"path.waypoints_m[{i + 2}]", f"the path turns back on itself at "
                             f"waypoint {i + 1} {w[i + 1].tolist()}")
        if not r > 0:
            raise InputError(f, key, f"the corner at waypoint {i + 1} {w[i + 1].tolist()} needs a "
                             f"radius > 0, got {r}")
        tangent[i + 1] = r * math.tan(abs(turn[i]) / 2.0)
    for i in range(m + 1):
        if tangent[i] + tangent[i + 1] > length[i] + 1e-9:
            key = (f"path.corner_radii_m[{i if tangent[i + 1] else i - 1}]"
                   if p.corner_radii_m else "path.corner_radius_m")
            raise InputError(f, key, (
                f"the corner radius is too large for the leg from waypoint {i} {w[i].tolist()} to "
                f"{i + 1} {w[i + 1].tolist()}: its arcs need {tangent[i] + tangent[i + 1]:.2f} m "
                f"of the leg's {length[i]:.2f} m"))
    b = _Builder(float(w[0, 0]), float(w[0, 1]), float(heading[0]))
    for i in range(m + 1):
        b.add(0.0, float(length[i] - tangent[i] - tangent[i + 1]), f"path leg {i}")
        if i < m and tangent[i + 1] > 0:
            r = radii[i]
            b.add(math.copysign(1.0 / r, turn[i]), r * abs(turn[i]),
                  f"path corner at waypoint {i + 1} {w[i + 1].tolist()} (radius {r:g} m)")
    return b


def plan_route(sc: Scenario) -> RoutePlan:
    """Lay out a route mission's route and its phases on it (raises InputError, naming the key)."""
    if sc.path is not None:
        b = _path_pieces(sc)
        route_end = b.s
        lead = sc.rovers[0]
        x0, y0 = sc.path.waypoints_m[0]
        gap = math.hypot(lead.start_xy_m[0] - x0, lead.start_xy_m[1] - y0)
        if gap > sc.guidance.lookahead_m:
            raise InputError(sc.source, "path.waypoints_m[0]", (
                f"the path starts {gap:.2f} m from the leader's start {list(lead.start_xy_m)}, "
                f"more than guidance.lookahead_m = {sc.guidance.lookahead_m:g} m: start the "
                "leader on it (its reference would join the path further on, skipping phases)"))
        phase_s, end_s, goals = _phase_plan(sc, None, route_end)
    else:
        lead = sc.rovers[0]
        b = _Builder(float(lead.start_xy_m[0]), float(lead.start_xy_m[1]),
                     math.radians(lead.start_heading_deg))
        phase_s, end_s, goals = _phase_plan(sc, b, math.inf)
    if b.s > MAX_ROUTE_M:
        raise InputError(sc.source, "phases" if sc.path is None else "path",
                         f"the route is {b.s:g} m long, more than {MAX_ROUTE_M:g} m")
    pieces, labels = b.finish()
    return RoutePlan(pieces, labels, tuple(phase_s), tuple(end_s), tuple(goals), float(b.s))


def run_times_s(sc: Scenario) -> tuple[float, float]:
    """(expected, bound) simulated time of a run of ``sc`` (s).

    ``duration_s`` if set, for both. A route mission lasts until its mission ends:
    expected, its nominal time; bound, ROUTE_TIME_MARGIN x that (the log is allocated for
    the bound, but untouched rows cost no memory: the pages are never written). A timed
    mission: the sum of its phases, its turns that end only on a heading at their nominal
    time (expected) or ROUTE_TIME_MARGIN x their bound (:func:`timed_phases_s`; the run
    ends with the mission). The expected time serves estimates: the archive's size, the
    recording's rate, the log's pages mapped at once."""
    if sc.duration_s > 0:
        return sc.duration_s, sc.duration_s
    if not is_route(sc):
        fixed, nominal, bound = timed_phases_s(sc)
        return fixed + nominal, fixed + ROUTE_TIME_MARGIN * bound
    nominal = nominal_time_s(sc, plan_route(sc))
    return nominal, ROUTE_TIME_MARGIN * nominal


def run_time_s(sc: Scenario) -> float:
    """The longest a run of ``sc`` may last (s): :func:`run_times_s`' bound."""
    return run_times_s(sc)[1]


def expected_time_s(sc: Scenario) -> float:
    """The time a run of ``sc`` is expected to take (s): :func:`run_times_s`' expected."""
    return run_times_s(sc)[0]


def timed_phases_s(sc: Scenario) -> tuple[float, float, float]:
    """(fixed, nominal, bound) simulated time of a timed mission's phases (s).

    ``fixed``: the phases' durations and rendezvous timeouts (Scenario.total_duration_s).
    ``nominal``: the time of its turns that end only on a heading (no duration), as
    rover_mj.mission ends them: the angle from the commanded heading at the turn's start to
    the target, over the rate. The commanded heading lags the integral of the mission's
    rates by half the turn ramp times the rate in force (shaping.turn_ramp_s, a symmetric
    ramp), and the turn ends that much early to land on its heading. ``bound``: the same,
    but a full circle for a turn whose angle lies within the ramps' reach of 0 or 2 pi (the
    shaped command may go either side of the target there)."""
    ramp = sc.shaping.turn_ramp_s
    psi = math.radians(sc.rovers[0].start_heading_deg) if sc.rovers else 0.0  # rates' integral
    prev = 0.0  # the turn rate in force before this phase
    nominal = bound = 0.0
    for ph, (_, rate) in zip(sc.phases, phase_motion(sc), strict=True):
        if ph.until_heading_deg is not None and rate != 0.0:
            sign = 1.0 if rate > 0 else -1.0
            start = psi - prev * ramp / 2.0  # the commanded heading when the turn starts
            angle = _turn_angle(start, math.radians(ph.until_heading_deg), rate > 0)
            t_turn = max(0.0, angle - sign * prev * ramp / 2.0) / abs(rate)
            slack = (abs(prev) + abs(rate)) * ramp + 1e-6
            near = angle < slack or angle > 2.0 * math.pi - slack
            if ph.duration_s <= 0:
                nominal += t_turn
                bound += (2.0 * math.pi + abs(prev) * ramp) / abs(rate) if near else t_turn
                psi = start + sign * angle  # (where the command settles: the heading)
            else:
                psi += rate * min(t_turn, ph.duration_s)
        elif ph.kind not in ("rendezvous", "stop"):
            psi += rate * ph.duration_s  # (a switch keeps the turn rate before it)
        prev = rate
    return sc.total_duration_s(), nominal, bound


def run_length_key(sc: Scenario, duration_s: float | None = None) -> tuple[str, str]:
    """The (file, key) that set a run's length, for the messages that refuse it:
    ``--duration`` when the command line gives one, else the scenario's ``duration_s``, or
    its phases over ``physics.dt_s``."""
    if duration_s is not None:
        return "<cli>", "--duration"
    return sc.source, "duration_s" if sc.duration_s > 0 else "physics.dt_s"


def nominal_time_s(sc: Scenario, plan: RoutePlan) -> float:
    """The mission's time at its commanded speeds (s): each phase's length on the route over
    its speed, a timed phase's duration, a rendezvous's timeout."""
    total = 0.0
    for ph, (speed, _), (a, b), end in zip(sc.phases, phase_motion(sc), plan.phase_s,
                                           plan.end_s, strict=True):
        if ph.kind == "rendezvous":
            total += ph.timeout_s
        elif math.isfinite(end) and ph.kind in MOVING:
            total += (b - a) / speed if b > a else 0.0
        else:
            total += ph.duration_s
    return total


def route_points(plan: RoutePlan, step_m: float = 0.25) -> np.ndarray:
    """(M, 2) points along the planned route, every ``step_m`` or closer (m)."""
    pts = []
    step_m = max(step_m, plan.length_m / 100000.0)  # at most ~1e5 points
    for row in plan.pieces[:-1]:
        length = row[S1] - row[S0]
        for ds in np.linspace(0.0, length, max(2, int(math.ceil(length / step_m)) + 1)):
            pts.append(piece_end(row, float(ds))[:2])
    if not pts:
        pts.append((plan.pieces[0, X0], plan.pieces[0, Y0]))
    return np.array(pts)


#: a route further than this outside the terrain map's zones gets a warning (m)
BOUNDS_MARGIN_M = 10.0


class RouteWarning(InputWarning):
    """A route that runs but may not be what was meant (the CLI prints it in one line)."""


def bounds_warning(plan: RoutePlan, bounds: tuple[float, float, float, float],
                   file: str) -> str:
    """The warning for a route that leaves the map's zones by more than BOUNDS_MARGIN_M
    (beyond them lies the map's default zone, and the world's ground is grown to hold the
    route), or "" if it stays inside."""
    pts = route_points(plan, step_m=1.0)
    xmin, ymin, xmax, ymax = bounds
    out = np.maximum.reduce([xmin - pts[:, 0], pts[:, 0] - xmax, ymin - pts[:, 1],
                             pts[:, 1] - ymax])
    i = int(np.argmax(out))
    if out[i] <= BOUNDS_MARGIN_M or xmax <= xmin:
        return ""
    return (f"{file}: the route leaves the terrain map's zones ([{xmin:g}, {xmax:g}] x "
            f"[{ymin:g}, {ymax:g}] m) by {out[i]:.1f} m at {pts[i].round(2).tolist()}: the "
            "default zone lies there")


# -- compiled: the reference and the guidance, once per step ---------------------------------
@njit_hot
def _project(row: np.ndarray, s_ref: float, px: float, py: float) -> float:
    """Arc length of the point of piece ``row`` nearest (px, py), on the branch nearest s_ref."""
    x0, y0, psi0, kap, s0 = row[X0], row[Y0], row[PSI0], row[KAPPA], row[S0]
    if abs(kap) <= STRAIGHT_KAPPA:
        return s0 + (px - x0) * math.cos(psi0) + (py - y0) * math.sin(psi0)
    cx, cy = x0 - math.sin(psi0) / kap, y0 + math.cos(psi0) / kap  # centre: r0 + n0 / kappa
    phi_ref = math.atan2(y0 - cy, x0 - cx) + kap * (s_ref - s0)  # the centre angle at s_ref
    d = math.atan2(py - cy, px - cx) - phi_ref
    d = d - 2.0 * math.pi * math.floor((d + math.pi) / (2.0 * math.pi))  # wrap to [-pi, pi)
    return s_ref + d / kap


@njit_hot
def _ramp(u: float, ramp: float, included: bool) -> tuple[float, float]:
    """A unit curvature step at u = 0 blended over ``ramp`` (m), centred on it: what the
    blend adds to a piece's curvature and heading at u, for a piece whose own curvature and
    heading already include the step (``included``: the joint is behind the piece's start)
    or do not. Returns (H(u) - [included], G(u) - u [included]), with H the smoothstep and G
    its integral."""
    y = 0.0 if ramp <= 0.0 else min(1.0, max(0.0, (u + 0.5 * ramp) / ramp))
    h = y * y * (3.0 - 2.0 * y)  # smoothstep, as the command shaper's turn-rate blend
    g = ramp * (y * y * y - 0.5 * y * y * y * y)  # its integral over u (y in [0, 1])
    if y >= 1.0:
        g = u  # past the blend: the whole step
    if included:
        return h - 1.0, g - u
    return h, g


@njit_hot
def route_reference(pieces: np.ndarray, n: int, i: int, s_prev: float, px: float, py: float,
                    ramp: float) -> tuple[int, float, float, float, float]:
    """The leader's reference on its route.

    Args:
        pieces: (P, 6) piece rows; the first ``n`` are the route (the last is unbounded).
        i: the piece the reference was on; s_prev: its arc length then (m).
        px, py: the leader's position (m); ramp: curvature blend length (m).

    Returns:
        (i, s, e, psi_ff, kappa_ff): the piece and arc length (m) of the leader's projection
        (never behind s_prev), the cross-track error e (m, > 0 left of the route), and the
        blended heading (rad, unwrapped) and curvature (1/m) at s.
    """
    s = max(s_prev, _project(pieces[i], s_prev, px, py))
    while s > pieces[i, S1] and i < n - 1:  # past this piece: project on the next one
        i += 1
        s = max(pieces[i, S0], _project(pieces[i], pieces[i, S0], px, py))
    row = pieces[i]
    x, y, psi = _pose(row[X0], row[Y0], row[PSI0], row[KAPPA], s - row[S0])
    e = -(px - x) * math.sin(psi) + (py - y) * math.cos(psi)  # e = (r_0 - r_ref) . n_ref
    kap = row[KAPPA]
    # blend the curvature jumps within ramp / 2 of s (the joints are the pieces' starts)
    j = i
    while j > 0 and pieces[j, S0] > s - 0.5 * ramp:
        dh, dg = _ramp(s - pieces[j, S0], ramp, True)
        jump = pieces[j, KAPPA] - pieces[j - 1, KAPPA]
        kap += jump * dh
        psi += jump * dg
        j -= 1
    j = i + 1
    while j < n and pieces[j, S0] < s + 0.5 * ramp:
        dh, dg = _ramp(s - pieces[j, S0], ramp, False)
        jump = pieces[j, KAPPA] - pieces[j - 1, KAPPA]
        kap += jump * dh
        psi += jump * dg
        j += 1
    return i, s, e, psi, kap
