"""Helpers for tests/test_coordination.py: the paper's fleet, closed forms, patch geometry, runs.

Nothing here asserts anything; the tests do. Patches are laid along the follower's
nominal track, computed from the mission commands as docs/scenarios.md describes the
shaping (speed ramp at ``shaping.accel_m_s2``, turn rate blended by a C1 smoothstep over
``shaping.turn_ramp_s``, heading integrating it). This is re-implemented here, not
imported, and the tests check from ``Result.zone`` which rover actually drove on which
patch instead of trusting the geometry.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Result, Simulation
from rover_mj.terrain import terrain_from_dict

G = 3.7  # Mars gravity (m/s^2)
DT = 1e-3  # default physics step (s)
EASY = (0.1, 0.07)  # (mu, beta s/m)
SATURATING = (0.3, 0.28)

LEADER = {"name": "leader", "mass_kg": 45.0, "f_max_n": 90.0, "saturation_delay_s": 0.5}
FOLLOWER1 = {"name": "follower1", "mass_kg": 30.0, "f_max_n": 45.0, "k_s2": 36.0, "c_s1": 24.0,
             "p_s1": 2.25, "saturation_delay_s": 0.5}
FOLLOWER2 = {"name": "follower2", "mass_kg": 15.0, "f_max_n": 30.0, "k_s2": 16.0, "c_s1": 16.0,
             "p_s1": 1.0, "saturation_delay_s": 1.0}
FLEET = (LEADER, FOLLOWER1, FOLLOWER2)


def v_bar(rover: dict, mu: float, beta: float, g: float = G) -> float:
    """Steady saturation speed on a patch (Eq. 68): (F_max - mu m g) / (beta m g)."""
    m, f = rover["mass_kg"], rover["f_max_n"]
    return (f - mu * m * g) / (beta * m * g)


def slot_speed(v0: float, w0: float, q_n: float, q_s: float) -> float:
    """Mission speed of a rigid slot, |v_nd| = sqrt((v0 + w0 Q_N)^2 + (w0 Q_S)^2) (Eq. 22)."""
    return math.hypot(v0 + w0 * q_n, w0 * q_s)


def eq71(vbar: float, wbar: float, q_n: float, q_s: float) -> float:
    """Leader's adapted speed (Eq. 71): sqrt(vbar^2 - (wbar Q_S)^2) - wbar Q_N."""
    return math.sqrt(vbar * vbar - (wbar * q_s) ** 2) - wbar * q_n


def frame(psi: float) -> tuple[np.ndarray, np.ndarray]:
    """(s, n) of a heading (Eqs. 3-4)."""
    s = np.array([math.cos(psi), math.sin(psi)])
    return s, np.array([-s[1], s[0]])


def slot_xy(r0, psi: float, q_n: float, q_s: float) -> np.ndarray:
    """r0 + q with q = -Q_N n0 - Q_S s0 (Eq. 23)."""
    s, n = frame(psi)
    return np.asarray(r0, float) - q_n * n - q_s * s


def fleet(q_n, q_s, psi_deg: float = 90.0, leader_xy=(0.0, 0.0), rovers=FLEET) -> list[dict]:
    """Rover dicts started at rest in their slots, all heading ``psi_deg``."""
    out = []
    psi = math.radians(psi_deg)
    for i, r in enumerate(rovers):
        d = dict(r, start_heading_deg=psi_deg)
        xy = leader_xy if i == 0 else slot_xy(leader_xy, psi, q_n[i - 1], q_s[i - 1])
        d["start_xy_m"] = [float(xy[0]), float(xy[1])]
        out.append(d)
    return out


def nominal_leader(t_turn_s: float, v_m_s: float, w_rad_s: float, t_end_s: float,
                   accel: float = 0.5, ramp_s: float = 1.0, psi0: float = math.pi / 2,
                   dt: float = DT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leader pose from shaped commands: straight at ``v`` from rest, turning at ``w`` from t_turn.

    Returns t (T,), xy (T, 2), psi (T,).
    """
    n = int(round(t_end_s / dt)) + 1
    t = np.arange(n) * dt
    xy = np.zeros((n, 2))
    psi = np.zeros(n)
    p, v, pos = psi0, 0.0, np.zeros(2)
    for k in range(n):
        tk = t[k]
        v += max(-accel * dt, min(accel * dt, v_m_s - v))
        x = min(1.0, max(0.0, (tk - t_turn_s) / ramp_s)) if tk >= t_turn_s else 0.0
        w = w_rad_s * x * x * (3.0 - 2.0 * x)
        p += w * dt
        psi[k], xy[k] = p, pos
        pos = pos + v * dt * np.array([math.cos(p), math.sin(p)])
    return t, xy, psi


def annular_sector(center, radius: float, half_width: float, phi_a: float, phi_b: float,
                   n: int = 48) -> list[list[float]]:
    """Closed polygon ring: the annulus [radius -+ half_width] between angles phi_a..phi_b about center."""
    c = np.asarray(center, float)
    ang = np.linspace(phi_a, phi_b, n)
    outer = c + (radius + half_width) * np.c_[np.cos(ang), np.sin(ang)]
    inner = c + (radius - half_width) * np.c_[np.cos(ang[::-1]), np.sin(ang[::-1])]
    ring = np.vstack([outer, inner, outer[:1]])
    return [[float(x), float(y)] for x, y in ring]


def turn_patch(t_turn_s: float, v: float, w: float, q_n: float, q_s: float, t_at_s: float,
               arc_m: float, half_width_m: float, start_arc_m: float = 0.0
               ) -> tuple[list[list[float]], float]:
    """A patch on a rigid slot's circle during a steady turn.

    The patch starts ``start_arc_m`` ahead of where the slot (Q_N, Q_S) is at nominal time
    ``t_at_s`` (turn fully ramped by then) and extends ``arc_m`` along the slot's circle in
    its direction of motion, ``half_width_m`` either side radially. Returns (ring, radius).
    """
    t, xy, psi = nominal_leader(t_turn_s, v, w, t_at_s)
    r0, p = xy[-1], psi[-1]
    s, n = frame(p)
    centre = r0 + (v / w) * n  # centre of the leader's circle (left of it for w > 0)
    slot = slot_xy(r0, p, q_n, q_s)
    rad = float(np.hypot(*(slot - centre)))
    phi = math.atan2(slot[1] - centre[1], slot[0] - centre[0]) + math.copysign(start_arc_m / rad, w)
    dphi = math.copysign(arc_m / rad, w)
    a, b = sorted((phi, phi + dphi))
    return annular_sector(centre, rad, half_width_m, a, b), rad


def terrain(zones: list[dict], easy=EASY):
    """Easy default ground plus zones."""
    return terrain_from_dict({"default": {"name": "easy", "kind": "easy", "mu": easy[0],
                                          "beta_s_per_m": easy[1]}, "zones": zones})


def poly_zone(name: str, mu_beta, ring, kind: str = "saturating") -> dict:
    return {"name": name, "kind": kind, "mu": mu_beta[0], "beta_s_per_m": mu_beta[1],
            "shape": "polygon", "vertices_m": ring}


def rect_zone(name: str, mu_beta, center, size, kind: str = "saturating") -> dict:
    return {"name": name, "kind": kind, "mu": mu_beta[0], "beta_s_per_m": mu_beta[1],
            "shape": "rectangle", "center_m": list(center), "size_m": list(size)}


def run(scenario: dict, zones: list[dict], duration_s: float, log_every: int = 1) -> Result:
    """Load and run a scenario dict on easy ground plus ``zones``."""
    sc = scenario_from_dict(copy.deepcopy(scenario))
    return Simulation(sc, terrain=terrain(zones)).run(duration_s, log_every=log_every)


def edges(flag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row indices where a boolean series turns on, and where it turns off."""
    f = np.r_[False, np.asarray(flag, bool), False].astype(np.int8)
    d = np.diff(f)
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def runs_of(flag: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) row ranges where a boolean series is True."""
    on, off = edges(flag)
    return list(zip(on.tolist(), off.tolist(), strict=True))


def float_arrays(res: Result) -> dict[str, np.ndarray]:
    """Every floating-point array field of a Result."""
    return {k: v for k, v in vars(res).items()
            if isinstance(v, np.ndarray) and np.issubdtype(v.dtype, np.floating)}


def path_projection(path_xy: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point (P, 2) to a polyline (K, 2) and the arc length of its nearest point."""
    a, b = path_xy[:-1], path_xy[1:]
    ab = b - a
    seg_len = np.hypot(ab[:, 0], ab[:, 1])
    keep = seg_len > 0
    a, ab, seg_len = a[keep], ab[keep], seg_len[keep]
    s0 = np.r_[0.0, np.cumsum(seg_len)][:-1]
    dist = np.empty(len(pts))
    arc = np.empty(len(pts))
    for i, p in enumerate(pts):
        u = np.clip(((p - a) * ab).sum(1) / seg_len**2, 0.0, 1.0)
        d = np.hypot(*(a + u[:, None] * ab - p).T)
        k = int(np.argmin(d))
        dist[i], arc[i] = d[k], s0[k] + u[k] * seg_len[k]
    return dist, arc
