"""Rigid formations (paper Sec. III, Eqs. 21-25) over fleet arrays.

A follower's slot is (Q_N, Q_S) in the leader's path frame: Q_N > 0 to the
leader's RIGHT, Q_S > 0 BEHIND it (Eq. 23). Pure numpy: no mujoco here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError
from .laws._jit import njit, njit_hot

if TYPE_CHECKING:
    from .scenario_types import Formation, Scenario

#: a slot must be able to reach its steady motion with this fraction of F_max
FEASIBLE_FORCE_FRACTION = 0.9


def slots(formation: Formation, n_followers: int, file: str = "<dict>",
          key: str = "formation") -> tuple[np.ndarray, np.ndarray]:
    """Slot separations (Q_N, Q_S), each (n_followers,), in metres."""
    fm = formation
    j = np.arange(1, n_followers + 1, dtype=float)
    if fm.shape != "general" and not fm.spacing_m > 0:
        raise InputError(file, f"{key}.spacing_m", f"must be > 0, got {fm.spacing_m}")
    if fm.shape == "line":
        side = 1.0 if fm.side == "right" else -1.0
        q_n, q_s = side * fm.spacing_m * j, np.zeros(n_followers)  # (Eq. 24)
    elif fm.shape in ("column", "convoy"):
        # convoy: Q_n is the path (arc) distance; its straight-line equivalent is a column
        q_n, q_s = np.zeros(n_followers), fm.spacing_m * j  # (Eq. 25)
    elif fm.shape == "wedge":
        if not 0.0 < fm.wedge_half_angle_deg < 90.0:
            raise InputError(file, f"{key}.wedge_half_angle_deg",
                             f"must be in (0, 90), got {fm.wedge_half_angle_deg}")
        a = math.radians(fm.wedge_half_angle_deg)
        rank = np.ceil(j / 2.0)  # 1, 1, 2, 2, ...
        arm = np.where(j % 2 == 1, 1.0, -1.0)  # odd: right arm, even: left arm
        q_n, q_s = arm * rank * fm.spacing_m * math.sin(a), rank * fm.spacing_m * math.cos(a)
    else:
        if len(fm.q_n_m) != n_followers or len(fm.q_s_m) != n_followers:
            raise InputError(file, key, f"a general formation needs q_n_m and q_s_m with one entry "
                             f"per follower ({n_followers}), got {len(fm.q_n_m)} and {len(fm.q_s_m)}")
        q_n, q_s = np.asarray(fm.q_n_m, float), np.asarray(fm.q_s_m, float)
    dist = np.hypot(q_n, q_s)
    if n_followers and np.any(dist < 1e-6):
        raise InputError(file, key, "a follower's slot coincides with the leader")
    pts = np.c_[q_n, q_s]
    for a in range(n_followers):
        for b in range(a + 1, n_followers):
            if np.hypot(*(pts[a] - pts[b])) < 1e-6:
                raise InputError(file, key, f"followers {a + 1} and {b + 1} share a slot")
    return q_n, q_s


def formation_size_m(q_n: np.ndarray, q_s: np.ndarray) -> float:
    """L = max_n |Q_n| (m), the formation's size in Eq. 36 (1 with no follower)."""
    return max(float(np.max(np.hypot(q_n, q_s))), 1e-9) if q_n.size else 1.0


@njit
def slot_q(q_n: np.ndarray, q_s: np.ndarray, dq_n: np.ndarray, dq_s: np.ndarray,
           ddq_n: np.ndarray, ddq_s: np.ndarray, psi0: np.ndarray, omega0: np.ndarray,
           omega0_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Separation vector and its rates for slots that may move in the leader's frame, (F, 2).

    With the slot as a complex number Z = Q_S + i Q_N and s0 = e^{i psi0}:
    q = -Z s0 (Eq. 23), q_dot = -(Z_dot + i omega0 Z) s0,
    q_ddot = -(Z_ddot + 2 i omega0 Z_dot + (i omega0_dot - omega0^2) Z) s0.

    Args:
        q_n, q_s, dq_n, dq_s, ddq_n, ddq_s: (F,) slot, its rate and acceleration (m, m/s, m/s^2).
        psi0, omega0, omega0_dot: (F,) or (1,) leader heading (rad), turn rate (rad/s), its rate.
    """
    nf = q_n.shape[0]
    q, q_d, q_dd = np.empty((nf, 2)), np.empty((nf, 2)), np.empty((nf, 2))
    slot_q_into(q_n, q_s, dq_n, dq_s, ddq_n, ddq_s, psi0, omega0, omega0_dot, q, q_d, q_dd)
    return q, q_d, q_dd


@njit_hot
def slot_q_into(q_n: np.ndarray, q_s: np.ndarray, dq_n: np.ndarray, dq_s: np.ndarray,
                ddq_n: np.ndarray, ddq_s: np.ndarray, psi0: np.ndarray, omega0: np.ndarray,
                omega0_dot: np.ndarray, q: np.ndarray, q_d: np.ndarray, q_dd: np.ndarray) -> None:
    """:func:`slot_q` into ``q``, ``q_d``, ``q_dd`` (F, 2) (no allocation: the fleet loop)."""
    one = psi0.shape[0] == 1  # one heading for all (a group's message): cos, sin once
    s0 = complex(math.cos(psi0[0]), math.sin(psi0[0])) if one else 0j
    for f in range(q_n.shape[0]):
        i = 0 if one else f
        if not one:
            s0 = complex(math.cos(psi0[i]), math.sin(psi0[i]))
        w, wd = omega0[i], omega0_dot[i]
        z = complex(q_s[f], q_n[f])
        zd = complex(dq_s[f], dq_n[f])
        zdd = complex(ddq_s[f], ddq_n[f])
        a = -z * s0  # q = -Q_N n0 - Q_S s0   (Eq. 23)
        b = -(zd + 1j * w * z) * s0
        c = -(zdd + 2j * w * zd + (1j * wd - w * w) * z) * s0
        q[f, 0], q[f, 1] = a.real, a.imag
        q_d[f, 0], q_d[f, 1] = b.real, b.imag
        q_dd[f, 0], q_dd[f, 1] = c.real, c.imag


@njit
def rigid_q(q_n: np.ndarray, q_s: np.ndarray, psi0: np.ndarray, omega0: np.ndarray,
            omega0_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Separation vector and its rates for rigid slots, all (F, 2).

    q = -Q_N n0 - Q_S s0 (Eq. 23), q_dot = omega0 (Q_N s0 - Q_S n0),
    q_ddot = (Q_N omega0_dot + Q_S omega0^2) s0 + (Q_N omega0^2 - Q_S omega0_dot) n0.

    Args:
        q_n, q_s: (F,) slot separations (m).
        psi0, omega0, omega0_dot: (F,) the leader's heading (rad), turn rate (rad/s)
            and its rate (rad/s^2), as each follower received them; (1,) broadcasts.
    """
    zero = np.zeros_like(q_n)
    return slot_q(q_n, q_s, zero, zero, zero, zero, psi0, omega0, omega0_dot)


@njit_hot
def smootherstep(tau: float) -> tuple[float, float, float]:
    """C2 profile x(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] and its first two derivatives."""
    tau = min(1.0, max(0.0, tau))
    x = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    xd = 30.0 * tau * tau * (1.0 - tau) ** 2
    xdd = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return x, xd, xdd


@njit_hot
def ladder_slots(t_s: float, t0_s: float, duration_s: float, lad: np.ndarray,
                 slot: np.ndarray) -> None:
    """A ladder's slots at ``t_s`` into ``slot`` (F, 6) = (Q_N, Q_S, dQ_N, dQ_S, ddQ_N, ddQ_S)
    from ``lad`` (F, 4) = (r0, r1, a0, a1): distance and bearing of Z = Q_S + i Q_N at the
    start and the end, swung with a C2 profile over ``duration_s`` from ``t0_s``."""
    x, xd, xdd = smootherstep((t_s - t0_s) / duration_s)
    xd, xdd = xd / duration_s, xdd / duration_s ** 2
    for f in range(lad.shape[0]):
        r0, r1, a0, a1 = lad[f, 0], lad[f, 1], lad[f, 2], lad[f, 3]
        r = r0 + (r1 - r0) * x
        rd, rdd = (r1 - r0) * xd, (r1 - r0) * xdd
        a = a0 + (a1 - a0) * x
        ad, add = (a1 - a0) * xd, (a1 - a0) * xdd
        c, s = math.cos(a), math.sin(a)  # e^{i a}
        # Z = r e^{ia}, Z' = (r' + i r a') e^{ia}, Z'' = (r'' - r a'^2 + i (2 r' a' + r a'')) e^{ia}
        slot[f, 0], slot[f, 1] = r * s, r * c
        u, w = rd, r * ad
        slot[f, 2], slot[f, 3] = u * s + w * c, u * c - w * s
        u, w = rdd - r * ad * ad, 2.0 * rd * ad + r * add
        slot[f, 4], slot[f, 5] = u * s + w * c, u * c - w * s


class Ladder:
    """A ladder transition between two slot sets (Sec. VII): each follower keeps its
    distance to the leader (interpolated if the two differ) while its bearing swings
    with a C2 profile over ``duration_s``.
    """

    def __init__(self, q_n0: np.ndarray, q_s0: np.ndarray, q_n1: np.ndarray, q_s1: np.ndarray,
                 t0_s: float, duration_s: float) -> None:
        self.r0, self.r1 = np.hypot(q_n0, q_s0), np.hypot(q_n1, q_s1)
        # bearing of Z = Q_S + i Q_N
        self.a0 = np.arctan2(q_n0, q_s0)
        self.a1 = np.arctan2(q_n1, q_s1)
        self.t0, self.T = t0_s, duration_s
        self._table = np.stack([self.r0, self.r1, self.a0, self.a1], axis=1)

    def slots(self, t_s: float) -> tuple[np.ndarray, ...]:
        """(Q_N, Q_S, dQ_N, dQ_S, ddQ_N, ddQ_S) at t_s, each (F,)."""
        out = np.empty((self.r0.shape[0], 6))
        ladder_slots(t_s, self.t0, self.T, self._table, out)
        return tuple(out[:, i].copy() for i in range(6))

    def table(self) -> np.ndarray:
        """(F, 4): r0, r1, a0, a1 (the form :func:`ladder_slots` takes; do not modify)."""
        return self._table

    def done(self, t_s: float) -> bool:
        return t_s >= self.t0 + self.T


@njit
def _remainder(x: float, y: float) -> float:
    """IEEE 754 remainder of x by y > 0: CPython's math.remainder, step for step."""
    absx, absy = abs(x), abs(y)
    m = np.fmod(absx, absy)
    c = absy - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:  # half-way: the even multiple
        r = m - 2.0 * np.fmod(0.5 * (absx - m), absy)
    return math.copysign(1.0, x) * r


@njit_hot
def path_add(xy: np.ndarray, psi: np.ndarray, s: np.ndarray, n: int, x_m: float, y_m: float,
             psi0: float, ds_m: float) -> int:
    """Record the leader's position (x_m, y_m) and heading psi0 after the ``n`` samples of
    ``xy`` (cap, 2), ``psi``, ``s`` (cap,) when it has moved ``ds_m`` of arc since the last;
    returns the new count. The caller keeps n < cap."""
    if n == 0:
        xy[0, 0], xy[0, 1], psi[0], s[0] = x_m, y_m, psi0, 0.0
        return 1
    d = math.hypot(x_m - xy[n - 1, 0], y_m - xy[n - 1, 1])
    if d < ds_m:
        return n
    prev = psi[n - 1]
    psi[n] = prev + _remainder(psi0 - prev, 2.0 * math.pi)  # unwrapped heading
    xy[n, 0], xy[n, 1] = x_m, y_m
    s[n] = s[n - 1] + d
    return n + 1


@njit
def _path_at(s: np.ndarray, xy: np.ndarray, psi: np.ndarray, arc: np.ndarray,
             window_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pos = np.empty((arc.shape[0], 2))
    head = np.empty(arc.shape[0])
    kappa = np.zeros(arc.shape[0])
    for f in range(arc.shape[0]):
        _path_point(s, xy, psi, arc[f], window_m, pos, head, kappa, f)
    return pos, head, kappa


@njit_hot
def _path_point(s: np.ndarray, xy: np.ndarray, psi: np.ndarray, a: float, window_m: float,
                pos: np.ndarray, head: np.ndarray, kappa: np.ndarray, f: int) -> None:
    """Row ``f`` of :func:`_path_at`: the point at arc length ``a`` (no allocation)."""
    n = s.shape[0]
    kappa[f] = 0.0
    if n < 2 or a <= s[0]:  # before the record: straight back along the first heading
        head[f] = psi[0]
        pos[f, 0] = xy[0, 0] + (a - s[0]) * math.cos(psi[0])
        pos[f, 1] = xy[0, 1] + (a - s[0]) * math.sin(psi[0])
        return
    k = min(np.searchsorted(s, a) - 1, n - 2)
    u = (a - s[k]) / (s[k + 1] - s[k])
    pos[f, 0] = xy[k, 0] + u * (xy[k + 1, 0] - xy[k, 0])
    pos[f, 1] = xy[k, 1] + u * (xy[k + 1, 1] - xy[k, 1])
    head[f] = psi[k] + u * (psi[k + 1] - psi[k])
    lo = np.searchsorted(s, a - window_m)
    hi = min(np.searchsorted(s, a + window_m), n - 1)
    if hi > lo:
        kappa[f] = (psi[hi] - psi[lo]) / (s[hi] - s[lo])  # kappa = d psi / d s


def slot_velocity_path(q_n: np.ndarray, q_s: np.ndarray, v0: float, omega0: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Slot velocity in the leader's path frame: (along s0, along n0), each (F,)."""
    return v0 + omega0 * q_n, -omega0 * q_s  # v_nd = v0 + q_dot   (Eq. 22)


def required_force_n(mass_kg: np.ndarray, mu: float, beta: float, g: float,
                     speed: np.ndarray, centripetal: np.ndarray) -> np.ndarray:
    """Force (N) to hold a steady motion: friction along the path, centripetal across it."""
    along = mass_kg * (mu + beta * speed) * g  # (mu + beta v) m g   (Eq. 16)
    return np.hypot(along, mass_kg * centripetal)


def check_feasible(sc: Scenario, file: str) -> None:
    """Refuse formation + turn combinations a slot cannot follow on easy terrain.

    For every phase: no slot may stop or move backwards along the leader's path,
    and each rover's steady motion (speed and centripetal acceleration of its
    slot) must need at most FEASIBLE_FORCE_FRACTION of its F_max on the easy
    terrain (the scenario's uniform or default zone).
    """
    from .route import is_route, plan_route
    from .scenario_types import phase_motion

    if len(sc.rovers) < 1:
        return
    plan = plan_route(sc) if is_route(sc) else None
    mu, beta = _easy_terrain(sc)
    g = sc.physics.g_m_s2
    mass = np.array([r.mass_kg for r in sc.rovers])
    fmax = np.array([r.f_max_n for r in sc.rovers])
    formation = sc.formation
    motion = phase_motion(sc)
    for i, (ph, (speed, w)) in enumerate(zip(sc.phases, motion, strict=True)):
        key = f"phases[{i}]"
        if ph.formation is not None:
            formation = ph.formation
        if ph.kind == "convoy" and formation.shape != "convoy":
            raise InputError(file, key, "a convoy phase needs a convoy formation "
                             "(formation = { shape = \"convoy\", spacing_m = ... })")
        if ph.kind in ("stop", "rendezvous"):
            continue
        q_n, q_s = slots(formation, len(sc.rovers) - 1, file, key)
        q_n, q_s = np.r_[0.0, q_n], np.r_[0.0, q_s]
        # a route's phase turns at v kappa on each curved piece it runs on (the piece named),
        # v as fast as it may enter the piece (slowing down from the phase before's speed)
        cases = [(key, speed, w)]
        if plan is not None:
            before = motion[i - 1][0] if i > 0 else 0.0
            cases = [(key, speed, 0.0)] + [
                (key if label == key else f"{key} ({label})", v, v * kap)
                for label, kap, v in plan.turn_cases(i, speed, before, sc.shaping.accel_m_s2)]
        for case_key, v_case, w_case in cases:
            _check_motion(sc, formation, q_n, q_s, v_case, w_case, mass, fmax, mu, beta, g, file,
                          case_key)


def _check_motion(sc: Scenario, formation: Formation, q_n: np.ndarray, q_s: np.ndarray,
                  speed: float, w: float, mass: np.ndarray, fmax: np.ndarray, mu: float,
                  beta: float, g: float, file: str, key: str) -> None:
    """check_feasible for one steady motion (speed, turn rate w) of the formation."""
    along, across = slot_velocity_path(q_n, q_s, speed, w)
    if formation.shape == "convoy":  # every follower runs along the leader's path
        along, across = np.full_like(q_n, speed), np.zeros_like(q_n)
    slot_speed = np.hypot(along, across)
    if speed > 0:
        bad = np.flatnonzero(along <= 1e-3 * speed)
        if bad.size:
            r = sc.rovers[bad[0]]
            raise InputError(file, key, (
                f"infeasible: in this turn (omega = {w:.3f} rad/s at {speed} m/s) the slot of "
                f"{r.name!r} (Q_N = {q_n[bad[0]]:.2f} m) would stop or move backwards; "
                f"the turn centre is {abs(speed / w) if w else math.inf:.2f} m from the leader"))
    need = required_force_n(mass, mu, beta, g, slot_speed, abs(w) * slot_speed)
    over = np.flatnonzero(need > FEASIBLE_FORCE_FRACTION * fmax)
    if over.size:
        k = over[0]
        raise InputError(file, key, (
            f"infeasible: the slot of {sc.rovers[k].name!r} moves at {slot_speed[k]:.2f} m/s "
            f"(turn rate {w:.3f} rad/s) and needs {need[k]:.1f} N on easy terrain, more than "
            f"{FEASIBLE_FORCE_FRACTION:.0%} of its F_max = {fmax[k]:.1f} N"))


def _easy_terrain(sc: Scenario) -> tuple[float, float]:
    path = sc.terrain_path()
    if path is None:
        return sc.uniform_mu, sc.uniform_beta_s_per_m
    from .terrain import load_terrain_map

    tm = load_terrain_map(path)
    return tm.default.mu, tm.default.beta_s_per_m
