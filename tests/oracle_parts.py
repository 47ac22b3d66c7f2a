"""TEST ORACLE parts (not part of the library): the Python objects of the former per-step loop.

The command shaper, the speed regulator, the convoy path record and the channels between
rovers, as the per-step Python loop used them. The mission loop (rover_mj.fleet_loop) runs the
same rules compiled; tests/oracle_sim.py builds the independent reference from these.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from rover_mj.coordination import IMPASSABLE_LAMBDA, MIN_SLOT_SPEED_M_S, regulator_kernel
from rover_mj.formations import _path_at, path_add
from rover_mj.laws.planar import norm2


class CommandShaper:
    """Shapes target speed and turn rate into smooth leader commands."""

    def __init__(self, accel_m_s2: float, turn_ramp_s: float, psi0d_rad: float) -> None:
        self.accel = accel_m_s2
        self.ramp = turn_ramp_s
        self.v_shaped = 0.0  # shaped mission speed (m/s)
        self.w_shaped = 0.0  # shaped mission turn rate (rad/s)
        self.v_cmd = 0.0  # v_0d = scale * v_shaped (m/s)
        self.w_cmd = 0.0  # omega_0d = scale * w_shaped (rad/s)
        self.psi_cmd = psi0d_rad  # psi_0d (rad)
        self._w_from = 0.0
        self._w_to = 0.0
        self._w_t0 = -math.inf

    def step(self, t_s: float, dt: float, v_target: float, w_target: float,
             scale: float = 1.0) -> tuple[float, float, float]:
        """Advance one step; returns (v_0d, omega_0d, psi_0d) for the PI.

        ``scale`` is the speed regulator's factor lambda, applied to both the speed
        and the turn rate (Eqs. 70-71: the turn radius is kept).
        """
        dv = v_target - self.v_shaped
        self.v_shaped += max(-self.accel * dt, min(self.accel * dt, dv))
        if w_target != self._w_to:
            self._w_from, self._w_to, self._w_t0 = self.w_shaped, w_target, t_s
        x = 1.0 if self.ramp <= 0 else min(1.0, max(0.0, (t_s - self._w_t0) / self.ramp))
        self.w_shaped = self._w_from + (self._w_to - self._w_from) * x * x * (3.0 - 2.0 * x)
        self.v_cmd = scale * self.v_shaped  # v_bar_0d = lambda v_0d   (Eqs. 69, 71)
        self.w_cmd = scale * self.w_shaped  # omega_bar_0d = lambda omega_0d   (Eq. 70)
        # psi_0d = psi_0d^preturn + int omega_0d dt   (Eq. 28)
        self.psi_cmd += self.w_cmd * dt
        return self.v_cmd, self.w_cmd, self.psi_cmd


@dataclass
class SpeedRegulator:
    """The leader's formation-speed regulator (Eqs. 68-71 as one scale factor lambda)."""

    n_rovers: int
    restore_per_s: float = 0.5  # rate at which lambda returns towards 1 (1/s)
    min_slot_speed_m_s: float = MIN_SLOT_SPEED_M_S  # slots slower than this: no ratio (m/s)
    impassable_lambda: float = IMPASSABLE_LAMBDA  # a report ratio below this: impassable

    def __post_init__(self) -> None:
        self.lam = 1.0
        self.latched = np.full(self.n_rovers, np.inf)  # per-rover ratio, min over its episode
        self.active = np.zeros(self.n_rovers, dtype=bool)

    def reset(self) -> None:
        """Forget every report (at a formation change)."""
        self.latched[:] = np.inf
        self.active[:] = False

    def update(self, reports_on: np.ndarray, report_speed: np.ndarray, slot_speed: np.ndarray,
               dt: float, enabled: bool = True) -> float:
        """One step: active reports (N,) with speeds, slot mission speeds (N,) -> lambda.

        Disabled (rendezvous, formation switches, ablation): reports are ignored and
        lambda returns to 1 at the restore rate.
        """
        self.lam = regulator_kernel(reports_on, report_speed, slot_speed, self.min_slot_speed_m_s,
                                    self.latched, self.active, self.lam, self.restore_per_s, dt,
                                    enabled)
        return self.lam

    @property
    def impassable(self) -> bool:
        """True when the most limiting report says the fleet cannot move."""
        return bool(self.active.any()) and float(self.latched.min()) < self.impassable_lambda

    def limiting(self) -> int:
        """Index of the most limiting rover (-1 if none)."""
        return int(np.argmin(self.latched)) if self.active.any() else -1


class LeaderPath:
    """The leader's travelled path as the followers record it from its messages (convoy).

    Samples are kept every ``ds_m`` of arc; positions are interpolated linearly, the
    heading and the curvature kappa = d psi / d s from the stored headings.
    """

    def __init__(self, ds_m: float = 0.01, capacity: int = 4096) -> None:
        self.ds = ds_m
        self.xy = np.zeros((capacity, 2))
        self.psi = np.zeros(capacity)  # unwrapped heading
        self.s = np.zeros(capacity)  # arc length
        self.n = 0

    def add(self, r0: np.ndarray, psi0: float) -> None:
        """Record the leader's position (2,) and heading (rad)."""
        if self.n == self.xy.shape[0]:
            self.xy = np.concatenate([self.xy, np.zeros_like(self.xy)])
            self.psi = np.concatenate([self.psi, np.zeros_like(self.psi)])
            self.s = np.concatenate([self.s, np.zeros_like(self.s)])
        self.n = path_add(self.xy, self.psi, self.s, self.n, float(r0[0]), float(r0[1]),
                          float(psi0), self.ds)

    def head_arc(self, r0: np.ndarray) -> float:
        """Arc length of the leader's current position r0 (beyond the last sample)."""
        n = self.n - 1
        return self.s[n] + norm2(r0[0] - self.xy[n, 0], r0[1] - self.xy[n, 1])

    def at(self, arc: np.ndarray, window_m: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (F, 2), heading (F,) and curvature (F,) at arc lengths (F,)."""
        n = self.n
        return _path_at(self.s[:n], self.xy[:n], self.psi[:n], np.asarray(arc, dtype=float),
                        window_m)


M = TypeVar("M")


@dataclass(slots=True)
class LeaderState:
    """Leader -> followers, continuous (Sec. VI.B). Arrays over leaders (L, ...)."""

    t_s: float  # time stamp (s)
    r0_m: np.ndarray  # (L, 2) position
    v0_m_s: np.ndarray  # (L, 2) velocity
    f0_n_kg: np.ndarray  # (L, 2) control force per unit mass after saturation (Eq. 30)
    psi0_rad: np.ndarray  # (L,) heading (s0, n0 follow from it, Eqs. 3-4)
    omega0_rad_s: np.ndarray  # (L,) turn rate
    omega0_dot_rad_s2: np.ndarray  # (L,) rate of the turn rate
    a0_m_s2: np.ndarray  # (L, 2) measured acceleration (convoy feed-forward)
    at_rest: bool  # the leader is at rest (rover_mj.fleet_laws.leader_kernel)
    q_n_m: np.ndarray  # (F,) each follower's slot Q_N (formation separations)
    q_s_m: np.ndarray  # (F,) each follower's slot Q_S
    dq_n_m_s: np.ndarray  # (F,) slot rates (a ladder transition moves the slots)
    dq_s_m_s: np.ndarray  # (F,)
    ddq_n_m_s2: np.ndarray  # (F,) slot accelerations
    ddq_s_m_s2: np.ndarray  # (F,)
    convoy: bool  # True: followers tailgate along the leader's path at arc distance q_s_m


@dataclass(frozen=True)
class FollowerReports:
    """Follower -> leader reports sent in one step, one row per reporting follower (Sec. VI.B).

    Event-triggered (a flag changed) and resent periodically; the leader drops a
    follower's flags when its newest report is older than the expiry.
    """

    t_s: float  # time stamp (s)
    follower: np.ndarray  # (k,) follower index (0 = first follower)
    saturated: np.ndarray  # (k,) saturation signal on (drive-limited for tau_n)
    speed_m_s: np.ndarray  # (k,) measured speed while the signal is on (v_bar_n), else 0
    in_formation: np.ndarray  # (k,) in its slot


class Broadcast(Generic[M]):
    """The leader's down-link: one broadcast that each follower receives after its own delay,
    or loses (its own draw: one per lossy follower and message, followers in order, from one
    stream). ``receive(f, t)`` -> follower f's last delivered message."""

    def __init__(self, delays_s, drop_probabilities, seed: int = 0) -> None:
        self.delay = [float(d) for d in delays_s]
        self.p = [float(q) for q in drop_probabilities]
        self._rng = np.random.default_rng(seed)
        self._queues: list[deque[tuple[float, M]]] = [deque() for _ in self.delay]
        self._last: list[M | None] = [None] * len(self.delay)

    def send(self, msg: M, t_s: float) -> None:
        for f, q in enumerate(self._queues):
            if self.p[f] > 0.0 and self._rng.random() < self.p[f]:
                continue
            q.append((t_s + self.delay[f], msg))

    def receive(self, f: int, t_s: float) -> M | None:
        q = self._queues[f]
        while q and q[0][0] <= t_s + 1e-12:
            self._last[f] = q.popleft()[1]
        return self._last[f]


class LinkBank:
    """One one-way link per follower, each with its own delay and loss.

    ``send(reports, t)`` drops each row with its follower's ``drop_probability`` (one draw per
    row of a lossy link, in row order, from one stream); ``receive(t)`` returns the reports
    delivered by ``t`` since the last call, one row each, in the order they were sent.
    """

    def __init__(self, delays_s, drop_probabilities, seed: int = 0) -> None:
        self.delay = np.asarray(delays_s, dtype=float)
        self.p = np.asarray(drop_probabilities, dtype=float)
        self._rng = np.random.default_rng(seed)
        self._queue: list[tuple[float, FollowerReports]] = []

    def send(self, msg: FollowerReports, t_s: float) -> None:
        """Offer a batch at time ``t_s``."""
        for i, f in enumerate(msg.follower):
            if self.p[f] > 0.0 and self._rng.random() < self.p[f]:
                continue
            row = slice(i, i + 1)
            self._queue.append((t_s + self.delay[f], FollowerReports(
                msg.t_s, msg.follower[row], msg.saturated[row], msg.speed_m_s[row],
                msg.in_formation[row])))

    def receive(self, t_s: float) -> list[FollowerReports]:
        """Reports delivered by ``t_s`` (each once)."""
        out = [m for a, m in self._queue if a <= t_s + 1e-12]
        if out:
            self._queue = [(a, m) for a, m in self._queue if a > t_s + 1e-12]
        return out
