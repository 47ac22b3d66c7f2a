"""Rigid formations (paper Sec. III, Eqs. 21-25) over fleet arrays.

A follower's slot is (Q_N, Q_S) in the leader's path frame: Q_N > 0 to the
leader's RIGHT, Q_S > 0 BEHIND it (Eq. 23). Pure numpy: no mujoco here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError
from .laws._jit import njit

if TYPE_CHECKING:
    from .scenario import Formation, Scenario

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
    elif fm.shape == "column":
        q_n, q_s = np.zeros(n_followers), fm.spacing_m * j  # (Eq. 25)
    elif fm.shape == "wedge":
        if not 0.0 < fm.wedge_half_angle_deg < 90.0:
            raise InputError(file, f"{key}.wedge_half_angle_deg",
                             f"must be in (0, 90), got {fm.wedge_half_angle_deg}")
        a = math.radians(fm.wedge_half_angle_deg)
        rank = np.ceil(j / 2.0)  # 1, 1, 2, 2, ...
        side = np.where(j % 2 == 1, 1.0, -1.0)  # odd: right arm, even: left arm
        q_n, q_s = side * rank * fm.spacing_m * math.sin(a), rank * fm.spacing_m * math.cos(a)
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


@njit
def rigid_q(q_n: np.ndarray, q_s: np.ndarray, psi0: np.ndarray, omega0: np.ndarray,
            omega0_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Separation vector and its rates for rigid slots, all (F, 2).

    Args:
        q_n, q_s: (F,) slot separations (m).
        psi0, omega0, omega0_dot: (F,) the leader's heading (rad), turn rate (rad/s)
            and its rate (rad/s^2), as each follower received them; (1,) broadcasts.
    """
    nf = q_n.shape[0]
    q = np.empty((nf, 2))
    q_d = np.empty((nf, 2))
    q_dd = np.empty((nf, 2))
    for f in range(nf):
        i = 0 if psi0.shape[0] == 1 else f
        c, s = math.cos(psi0[i]), math.sin(psi0[i])  # s0 = (c, s), n0 = k x s0 = (-s, c)
        w, wd = omega0[i], omega0_dot[i]
        # q = -Q_N n0 - Q_S s0   (Eq. 23)
        qx = q_n[f] * s - q_s[f] * c
        qy = -q_n[f] * c - q_s[f] * s
        # J q (q turned +90 deg) = Q_N s0 - Q_S n0
        jx, jy = -qy, qx
        q[f, 0], q[f, 1] = qx, qy
        # q_dot = omega0 (Q_N s0 - Q_S n0)
        q_d[f, 0], q_d[f, 1] = w * jx, w * jy
        # q_dd = omega0_dot J q - omega0^2 q
        #      = (Q_N omega0_dot + Q_S omega0^2) s0 + (Q_N omega0^2 - Q_S omega0_dot) n0
        q_dd[f, 0] = wd * jx - w * w * qx
        q_dd[f, 1] = wd * jy - w * w * qy
    return q, q_d, q_dd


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
    from .scenario import turn_rate

    if len(sc.rovers) < 1:
        return
    mu, beta = _easy_terrain(sc)
    g = sc.physics.g_m_s2
    mass = np.array([r.mass_kg for r in sc.rovers])
    fmax = np.array([r.f_max_n for r in sc.rovers])
    formation = sc.formation
    speed = 0.0
    for i, ph in enumerate(sc.phases):
        key = f"phases[{i}]"
        if ph.formation is not None:
            formation = ph.formation
        if ph.kind == "stop":
            speed = 0.0
            continue
        if ph.speed_m_s is not None:
            speed = ph.speed_m_s
        w = turn_rate(ph, speed)
        q_n, q_s = slots(formation, len(sc.rovers) - 1, file, key)
        q_n, q_s = np.r_[0.0, q_n], np.r_[0.0, q_s]
        along, across = slot_velocity_path(q_n, q_s, speed, w)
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
