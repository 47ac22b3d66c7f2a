"""Mission timeline and command shaping (pure Python/numpy, no mujoco).

The mission turns the scenario's phases into targets (v_0d, omega_0d,
formation) at each time; the shaper makes the commands the leader's PI sees:
speed rate-limited at ``shaping.accel_m_s2``, turn rate blended with a C1
smoothstep over ``shaping.turn_ramp_s`` (a step in omega_0d would make
omega_0_dot spike and saturate every follower: see PAPER-NOTES). The desired
heading integrates the shaped turn rate (Eq. 28).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .scenario_types import Formation, Scenario, phase_motion


@dataclass(frozen=True)
class Segment:
    """The phase in force: what the leader is asked to do."""

    index: int  # phase index in the scenario
    kind: str
    t0_s: float  # when it started (s)
    t1_s: float  # when it ends (s); inf for a rendezvous (ends on the flags) or a final stop
    speed_m_s: float  # v_0d target (m/s)
    turn_rate_rad_s: float  # omega_0d target (rad/s)
    formation: Formation  # formation in force (the target one during a switch)
    transition: str  # "step" or "ladder" (switch phases)
    timeout_s: float  # rendezvous timeout (s)
    turn_to_rad: float = math.inf  # turn: the angle to turn before the phase ends (rad)
    s1_m: float = math.inf  # route missions: the arc length at which it ends (m)
    goal: tuple[float, float, float] | None = None  # a goto's waypoint and tolerance (m)
    ladder_len_s: float = 0.0  # a ladder's duration when the phase ends on the route (s)

    @property
    def ladder_s(self) -> float:
        """How long the ladder transition into this segment's formation takes (s); 0 for
        any other segment (the formation changes in one step)."""
        if self.kind == "switch" and self.transition == "ladder":
            return self.t1_s - self.t0_s if math.isfinite(self.t1_s) else self.ladder_len_s
        return 0.0

    @property
    def adapt(self) -> bool:
        """Speed adaptation is off during rendezvous and commanded formation switches."""
        return self.kind not in ("rendezvous", "switch")


class Mission:
    """The timeline as a state machine: phases run in order, each from the end of the last.

    A rendezvous phase ends when every follower reports in formation (``advance``'s
    ``all_in_formation``), or is aborted after its timeout.
    """

    def __init__(self, sc: Scenario) -> None:
        from .route import is_route, plan_route

        self.phases = sc.phases
        self.motion = phase_motion(sc)
        self.route = plan_route(sc) if is_route(sc) else None
        self.formation = sc.formation
        self.segment: Segment | None = None
        self.finished = not self.phases
        self.aborted = ""
        self.events: list[tuple[float, str, str]] = []  # (t, kind, text) since the last drain
        self._k = -1
        self._psi = 0.0
        self._psi_start = 0.0

    def _start(self, k: int, t_s: float) -> None:
        self._k = k
        if k >= len(self.phases):
            self.segment, self.finished = None, True
            self.events.append((t_s, "mission_end", "all phases done"))
            return
        ph = self.phases[k]
        if ph.formation is not None:
            self.formation = ph.formation
        speed, rate = self.motion[k]
        if ph.kind == "rendezvous":
            t1 = math.inf
        elif ph.kind == "stop" and ph.duration_s <= 0:
            t1 = math.inf
        else:
            t1 = t_s + ph.duration_s
        turn_to, s1, goal = math.inf, math.inf, None
        if self.route is not None:  # the route's geometry ends it, or its clock
            s1, goal = self.route.end_s[k], self.route.goal[k]
            if math.isfinite(s1):
                t1 = math.inf
        elif ph.until_heading_deg is not None:
            target = math.radians(ph.until_heading_deg)
            d = (target - self._psi) if rate > 0 else (self._psi - target)
            turn_to = d % (2.0 * math.pi)  # the way the turn goes, less than a full circle
            if ph.duration_s <= 0:
                t1 = math.inf
        self._psi_start = self._psi
        self.segment = Segment(k, ph.kind, t_s, t1, speed, rate, self.formation, ph.transition,
                               ph.timeout_s, turn_to, s1, goal, ph.duration_s)
        self.events.append((t_s, "phase_start", f"phase {k}: {ph.kind}"))

    def advance(self, t_s: float, all_in_formation: bool, psi_cmd: float = 0.0,
                omega_cmd: float = 0.0, ramp_s: float = 0.0, s_m: float = 0.0,
                arrived: bool = False) -> Segment | None:
        """The segment in force at ``t_s`` (None once the mission is over).

        ``psi_cmd`` (the commanded heading, unwrapped), ``omega_cmd`` and the turn ramp
        time end a turn on its heading: the phase ends when the heading still to come
        while the turn rate ramps down (|omega| ramp / 2) completes the turn. On a route,
        ``s_m`` (the leader's arc length along it) ends a phase at its end, and ``arrived``
        (the leader within a goto's tolerance of its waypoint) ends a goto.
        """
        self._psi = psi_cmd
        if self._k < 0:
            if not self.phases:
                return None
            self._start(0, t_s)
        while self.segment is not None:
            seg = self.segment
            if seg.kind == "rendezvous":
                if all_in_formation:
                    self.events.append((t_s, "rendezvous_done", "every follower in formation"))
                    self._start(seg.index + 1, t_s)
                    continue
                if t_s - seg.t0_s >= seg.timeout_s:
                    self.aborted = f"rendezvous timed out after {seg.timeout_s:g} s"
                    self.events.append((t_s, "mission_aborted", self.aborted))
                    self.segment, self.finished = None, True
                break
            turned = abs(psi_cmd - self._psi_start)
            if (t_s >= seg.t1_s or turned + abs(omega_cmd) * ramp_s / 2.0 >= seg.turn_to_rad
                    or s_m >= seg.s1_m or (arrived and seg.goal is not None)):
                arrived = False  # (it ended this goto, not the next phase)
                self._start(seg.index + 1, t_s)
                continue
            break
        return self.segment

    @property
    def psi_start(self) -> float:
        """Commanded heading when the segment in force began (rad): a turn ends on it."""
        return self._psi_start

    def drain_events(self) -> list[tuple[float, str, str]]:
        """Events since the last call."""
        ev, self.events = self.events, []
        return ev


