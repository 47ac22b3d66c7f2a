"""Communication between rovers: typed messages through channel objects (Fig. 1).

Followers never read the leader's variables: they read the last message a
channel delivered. The ideal channel delivers every message at once; delay,
loss and noise are properties of a channel (see :class:`Channel`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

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


class Channel(Generic[M]):
    """A one-way link: ``send(msg, t)``, ``receive(t)`` -> last delivered message.

    Args:
        delay_s: fixed latency (s); 0 = same step.
        drop_probability: chance that a message is lost (independent draws).
        seed: seed of the loss draws (bit-identical runs for the same seed).
    """

    def __init__(self, delay_s: float = 0.0, drop_probability: float = 0.0, seed: int = 0) -> None:
        self.delay_s = float(delay_s)
        self.drop_probability = float(drop_probability)
        self._rng = np.random.default_rng(seed)
        self._queue: deque[tuple[float, M]] = deque()
        self._last: M | None = None

    def send(self, msg: M, t_s: float) -> None:
        """Offer a message at time ``t_s``."""
        if self.drop_probability > 0.0 and self._rng.random() < self.drop_probability:
            return
        if self.delay_s <= 0.0:
            self._last = msg
        else:
            self._queue.append((t_s + self.delay_s, msg))

    def receive(self, t_s: float) -> M | None:
        """The newest message delivered by ``t_s`` (None before the first)."""
        q = self._queue
        while q and q[0][0] <= t_s + 1e-12:
            self._last = q.popleft()[1]
        return self._last


class LinkBank:
    """N parallel one-way links (one per follower) with the same delay and loss.

    ``send(reports, t)`` drops each row independently with ``drop_probability``;
    ``receive(t)`` returns the batches delivered by ``t`` since the last call, oldest first.
    """

    def __init__(self, delay_s: float = 0.0, drop_probability: float = 0.0, seed: int = 0) -> None:
        self.delay_s = float(delay_s)
        self.drop_probability = float(drop_probability)
        self._rng = np.random.default_rng(seed)
        self._queue: deque[tuple[float, FollowerReports]] = deque()

    def send(self, msg: FollowerReports, t_s: float) -> None:
        """Offer a batch at time ``t_s``."""
        if self.drop_probability > 0.0:
            keep = self._rng.random(msg.follower.size) >= self.drop_probability
            if not keep.all():
                msg = FollowerReports(msg.t_s, msg.follower[keep], msg.saturated[keep],
                                      msg.speed_m_s[keep], msg.in_formation[keep])
        if msg.follower.size:
            self._queue.append((t_s + self.delay_s, msg))

    def receive(self, t_s: float) -> list[FollowerReports]:
        """Batches delivered by ``t_s`` (each once)."""
        out = []
        q = self._queue
        while q and q[0][0] <= t_s + 1e-12:
            out.append(q.popleft()[1])
        return out


def stream_seed(seed: int, stream: int) -> int:
    """A deterministic, independent seed per random stream of a run (0: the leader's
    down-link, 1: the followers' up-links)."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])
