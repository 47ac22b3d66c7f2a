"""Mission timeline and command shaping (pure Python/numpy, no mujoco).

The timeline turns the scenario's phases into targets (v_0d, omega_0d,
formation) at each time; the shaper makes the commands the leader's PI sees:
speed rate-limited at ``shaping.accel_m_s2``, turn rate blended with a C1
smoothstep over ``shaping.turn_ramp_s`` (a step in omega_0d would make
omega_0_dot spike and saturate every follower: see PAPER-NOTES). The desired
heading integrates the shaped turn rate (Eq. 28).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .scenario import Formation, Scenario, turn_rate


@dataclass(frozen=True)
class Segment:
    """A resolved phase: what the leader is asked to do from t0_s to t1_s."""

    index: int  # phase index in the scenario
    kind: str
    t0_s: float
    t1_s: float
    speed_m_s: float  # v_0d target (m/s)
    turn_rate_rad_s: float  # omega_0d target (rad/s)
    formation: Formation  # formation in force


def resolve(sc: Scenario) -> list[Segment]:
    """Phases -> time segments (speeds carried over where a phase gives none)."""
    segs, t, speed, formation = [], 0.0, 0.0, sc.formation
    for i, ph in enumerate(sc.phases):
        if ph.formation is not None:
            formation = ph.formation
        if ph.kind == "stop":
            speed = 0.0
        elif ph.speed_m_s is not None:
            speed = ph.speed_m_s
        w = turn_rate(ph, speed)
        t1 = t + ph.duration_s if ph.duration_s > 0 or ph.kind != "stop" else math.inf
        segs.append(Segment(i, ph.kind, t, t1, speed, w, formation))
        t = t1
    return segs


class Timeline:
    """Targets of the mission at time t (phases are consumed in order)."""

    def __init__(self, sc: Scenario) -> None:
        self.segments = resolve(sc)
        self.initial_formation = sc.formation
        self._k = 0

    def at(self, t_s: float) -> Segment | None:
        """The segment in force at ``t_s`` (None before the first / after the last)."""
        while self._k < len(self.segments) and t_s >= self.segments[self._k].t1_s:
            self._k += 1
        return self.segments[self._k] if self._k < len(self.segments) else None


class CommandShaper:
    """Shapes target speed and turn rate into smooth leader commands."""

    def __init__(self, accel_m_s2: float, turn_ramp_s: float, psi0d_rad: float) -> None:
        self.accel = accel_m_s2
        self.ramp = turn_ramp_s
        self.v_cmd = 0.0  # shaped v_0d (m/s)
        self.w_cmd = 0.0  # shaped omega_0d (rad/s)
        self.psi_cmd = psi0d_rad  # psi_0d (rad)
        self._w_from = 0.0
        self._w_to = 0.0
        self._w_t0 = -math.inf

    def step(self, t_s: float, dt: float, v_target: float, w_target: float) -> tuple[float, float, float]:
        """Advance one step; returns (v_0d, omega_0d, psi_0d) for the PI."""
        dv = v_target - self.v_cmd
        self.v_cmd += max(-self.accel * dt, min(self.accel * dt, dv))
        if w_target != self._w_to:
            self._w_from, self._w_to, self._w_t0 = self.w_cmd, w_target, t_s
        x = 1.0 if self.ramp <= 0 else min(1.0, max(0.0, (t_s - self._w_t0) / self.ramp))
        self.w_cmd = self._w_from + (self._w_to - self._w_from) * x * x * (3.0 - 2.0 * x)
        # psi_0d = psi_0d^preturn + int omega_0d dt   (Eq. 28)
        self.psi_cmd += self.w_cmd * dt
        return self.v_cmd, self.w_cmd, self.psi_cmd
