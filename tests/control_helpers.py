"""Helpers for the control tests: fleets, slots, nominal tracks, patches along tracks.

Nothing here asserts anything; the tests do. The nominal track of a scenario is
computed from the mission commands alone (the same phase timing and
``CommandShaper`` the simulator uses, integrated with the same 1 ms step): the
leader follows its shaped commands to within centimetres, so patches laid along
these tracks are entered by the rover they are meant for, and the tests check
that from ``Result.zone`` instead of trusting it.
"""

from __future__ import annotations

import math

import numpy as np

from rover_mj.scenario import Scenario
from rover_mj.terrain import TerrainMap, terrain_from_dict

G = 3.7  # Mars gravity (m/s^2)
DT = 1e-3  # default physics step (s)
EASY = (0.1, 0.07)  # (mu, beta s/m)
DIFFICULT = (0.2, 0.14)
SATURATING = (0.3, 0.28)

PAPER_LEADER = {"mass_kg": 45.0, "f_max_n": 90.0, "k_p_s1": 32.0, "k_i_s2": 64.0}
PAPER_F1 = {"mass_kg": 30.0, "f_max_n": 45.0, "k_s2": 36.0, "c_s1": 24.0, "p_s1": 2.25}
PAPER_F2 = {"mass_kg": 15.0, "f_max_n": 30.0, "k_s2": 16.0, "c_s1": 16.0, "p_s1": 1.0}


def frame(psi_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(s, n) of a heading: s = (cos, sin), n = k x s (Eqs. 3-4)."""
    s = np.array([math.cos(psi_rad), math.sin(psi_rad)])
    return s, np.array([-s[1], s[0]])


def slot_xy(leader_xy, psi_deg: float, q_n: float, q_s: float = 0.0) -> list[float]:
    """Position of slot (Q_N, Q_S) for a leader at ``leader_xy`` heading ``psi_deg``: r0 + q (Eq. 23)."""
    s, n = frame(math.radians(psi_deg))
    return [float(v) for v in np.asarray(leader_xy, float) - q_n * n - q_s * s]


def fleet(followers: list[dict], psi_deg: float, q_n, q_s=None, leader: dict | None = None,
          leader_xy=(0.0, 0.0)) -> list[dict]:
    """Rover dicts: a leader and followers started at rest in their slots, all heading ``psi_deg``."""
    q_s = np.zeros(len(followers)) if q_s is None else q_s
    out = [{"name": "leader", **(leader or PAPER_LEADER), "start_xy_m": list(leader_xy),
            "start_heading_deg": psi_deg}]
    for i, f in enumerate(followers):
        out.append({"name": f"follower{i + 1}", **f, "start_heading_deg": psi_deg,
                    "start_xy_m": slot_xy(leader_xy, psi_deg, float(q_n[i]), float(q_s[i]))})
    return out


def nominal_tracks(sc: Scenario, q_n: np.ndarray, q_s: np.ndarray, duration_s: float,
                   dt: float = DT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tracks of the leader and the rigid slots if the leader followed its shaped commands exactly.

    The shaping is re-implemented here from docs/physics.md (speed rate-limited at
    ``shaping.accel_m_s2``, turn rate blended by a C1 smoothstep over ``shaping.turn_ramp_s``,
    psi_0d integrating it); only straight/turn/stop phases are handled.
    Returns (t (T,), psi (T,), xy (T, 1 + F, 2)).
    """
    bounds, speed = [], 0.0
    t_end = 0.0
    for ph in sc.phases:
        speed = 0.0 if ph.kind == "stop" else (ph.speed_m_s if ph.speed_m_s is not None else speed)
        rate = (ph.turn_rate_rad_s if ph.turn_rate_rad_s is not None
                else (0.0 if ph.turn_radius_m is None else
                      (1 if ph.turn_direction == "left" else -1) * speed / ph.turn_radius_m))
        t_end += ph.duration_s if ph.duration_s > 0 else math.inf
        bounds.append((t_end, speed, rate if ph.kind == "turn" else 0.0))
    acc, ramp = sc.shaping.accel_m_s2, sc.shaping.turn_ramp_s
    steps = int(round(duration_s / dt))
    t = np.arange(steps + 1) * dt
    psi = np.empty(steps + 1)
    r0 = np.empty((steps + 1, 2))
    pos = np.asarray(sc.rovers[0].start_xy_m, float).copy()
    p = math.radians(sc.rovers[0].start_heading_deg)
    v = w = w_from = w_to = 0.0
    w_t0 = -math.inf
    for k in range(steps + 1):
        tk = t[k]
        seg = next((b for b in bounds if tk < b[0]), None)
        v_t, w_t = (seg[1], seg[2]) if seg is not None else (0.0, 0.0)
        v += max(-acc * dt, min(acc * dt, v_t - v))
        if w_t != w_to:
            w_from, w_to, w_t0 = w, w_t, tk
        x = 1.0 if ramp <= 0 else min(1.0, max(0.0, (tk - w_t0) / ramp))
        w = w_from + (w_to - w_from) * x * x * (3.0 - 2.0 * x)
        p += w * dt
        psi[k], r0[k] = p, pos
        pos = pos + v * dt * np.array([math.cos(p), math.sin(p)])
    s = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    n = np.stack([-s[:, 1], s[:, 0]], axis=1)
    q_n, q_s = np.asarray(q_n, float), np.asarray(q_s, float)
    slots_xy = r0[:, None, :] - q_n[None, :, None] * n[:, None, :] - q_s[None, :, None] * s[:, None, :]
    return t, psi, np.concatenate([r0[:, None, :], slots_xy], axis=1)


def band(track_xy: np.ndarray, half_width_m: float, every: int = 100) -> list[list[float]]:
    """A closed polygon ring of half-width ``half_width_m`` around a (T, 2) track (a patch on it)."""
    pts = track_xy[::every]
    if (len(track_xy) - 1) % every:
        pts = np.vstack([pts, track_xy[-1]])
    d = np.gradient(pts, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    left = pts + half_width_m * np.c_[-d[:, 1], d[:, 0]]
    right = pts - half_width_m * np.c_[-d[:, 1], d[:, 0]]
    ring = np.vstack([right, left[::-1]])
    return [[float(x), float(y)] for x, y in ring] + [[float(ring[0, 0]), float(ring[0, 1])]]


def patch_terrain(patches: list[tuple[str, tuple[float, float], list]],
                  easy: tuple[float, float] = EASY) -> TerrainMap:
    """Easy default ground plus polygon patches (name, (mu, beta), ring)."""
    zones = [{"name": name, "kind": "difficult", "mu": mb[0], "beta_s_per_m": mb[1],
              "shape": "polygon", "vertices_m": ring} for name, mb, ring in patches]
    return terrain_from_dict({"default": {"name": "easy", "kind": "easy", "mu": easy[0],
                                          "beta_s_per_m": easy[1]}, "zones": zones})


def index_at(t_s: np.ndarray, t: float) -> int:
    """Row of the log at (the first logged time >=) ``t``."""
    return int(np.searchsorted(t_s, t - 1e-9))


def _pnorm2(k, c, p, de, de_dot, dtheta, g):
    """|x|^2_P per follower for P = blockdiag(Gamma_n, g I) (Eqs. 54-55), summed over X, Y."""
    kk, cc, pp = k[None, :, None], c[None, :, None], p[None, :, None]
    quad = ((kk + pp * cc) * de * de + 2.0 * pp * de * de_dot + de_dot * de_dot).sum(-1)
    return quad + g * (dtheta * dtheta).sum((-1, -2))


def leader_turn_rate(r, m0: float, guard_m_s: float = 0.05) -> np.ndarray:
    """omega_0 = f_0 . n_0 / v_0 as the leader senses it (f_0 = applied force / m_0), (T,)."""
    psi0 = r.heading_rad[:, 0]
    f0 = r.f_applied_n[:, 0] / m0
    speed = np.maximum(np.hypot(r.v_m_s[:, 0, 0], r.v_m_s[:, 0, 1]), guard_m_s)
    return (-f0[:, 0] * np.sin(psi0) + f0[:, 1] * np.cos(psi0)) / speed


def lyapunov_step_bound(r, k, c, p, q_n, q_s, m0: float, g: float = G, dt: float = DT,
                        safety: float = 2.0):
    """Per-step increase of V_n that the discretisation alone can explain, (T-1, F).

    For a quadratic V = 0.5 x^T P x and constant terrain, exactly
        V_{k+1} - V_k = dt V_dot(x_k) + 0.5 |dx|^2_P + grad V(x_k) . m_k,
    where V_dot is Eq. 59 (<= 0), dx the logged one-step increment and
    m_k = dx - dt f(x_k) the local error of the simulator's step w.r.t. the continuous
    closed loop f (Eqs. 52, 45-48). Each part of the step is a forward/semi-implicit
    Euler evaluation at t_k or t_{k+1}, so m_k is bounded by one step's change of the
    terms involved (first-order Taylor):
      e:     positions advance with end-of-step velocities and the slot rotates with the
             leader's actual heading: |m_e| <= dt^2 (|e_dd| + |q_dd|)
             + |Q| dt^2 (omega0^2 / 2 + mu0 g |omega0| / v0)   (the leader's Coulomb force
             opposes its predicted velocity, so it turns faster than the f0.n0/v0 it reports);
      e_dot: Coulomb directions at the predicted velocities, g dt (mu_n |ds_n| + mu_0 |ds_0|),
             and the one-step-lagged omega0_dot in q_dd, |Q| |omega0_{k+1} - 2 omega0_k + omega0_{k-1}|;
      theta: regressors (s_n, s_0, v_n, v_0) sampled at t_k or t_{k+1}: dt |sigma| |d phi|.
    The bound returned is dt V_dot + 0.5 |dx|^2_P + safety * (sum of those) + round-off
    (V's sensitivities times a few ulp of its inputs). ``safety`` = 2 covers the neglected
    higher-order Taylor terms.
    Returns (dV, bound, valid) with valid False on steps where any rover's zone changes.
    """
    k, c, p = (np.asarray(a, float) for a in (k, c, p))
    q_n, q_s = np.asarray(q_n, float), np.asarray(q_s, float)
    if not np.allclose(np.diff(r.t_s), dt, rtol=1e-6):
        raise ValueError("lyapunov_step_bound needs a log of every step (log_every=1)")
    V = r.lyapunov
    dV = np.diff(V, axis=0)
    e, ed, th = r.e_m, r.e_dot_m_s, r.theta
    de, ded = np.diff(e, axis=0), np.diff(ed, axis=0)
    # the estimates' increment of step k, dt * sigma_k phi_k (Eqs. 45-48) where estimating,
    # rebuilt from the logged state (not from Result.theta: see the row-semantics test)
    sigma_v = ed + p[None, :, None] * e
    psi = r.heading_rad
    s_all = np.stack([np.cos(psi), np.sin(psi)], axis=-1)  # (T, N, 2)
    phi = np.stack([s_all[:, 1:], -np.broadcast_to(s_all[:, :1], e.shape), r.v_m_s[:, 1:],
                    -np.broadcast_to(r.v_m_s[:, :1], e.shape)], axis=2)  # (T, F, 4, 2)
    dth = (dt * sigma_v[:, :, None, :] * phi * r.estimating[:, :, None, None])[:-1]
    second = 0.5 * _pnorm2(k, c, p, de, ded, dth, g)
    T = len(V)
    om = leader_turn_rate(r, m0)
    om_dot = np.r_[0.0, np.diff(om) / dt]
    d2om = np.zeros(T)
    d2om[1:-1] = np.abs(om[2:] - 2.0 * om[1:-1] + om[:-2])
    Q = np.hypot(q_n, q_s)[None, :]
    qdd = Q * np.sqrt(om_dot**2 + om**4)[:, None]
    v0 = np.maximum(np.hypot(r.v_m_s[:, 0, 0], r.v_m_s[:, 0, 1]), 0.05)
    mu0 = r.mu[:, [0]]
    grad_e = np.linalg.norm((k + p * c)[None, :, None] * e + p[None, :, None] * ed, axis=-1)
    sigma = np.linalg.norm(sigma_v, axis=-1)
    ds = np.linalg.norm(np.diff(s_all, axis=0), axis=-1)  # |s_{k+1} - s_k|
    m_e = dt * np.linalg.norm(ded, axis=-1) + dt**2 * qdd[:-1] + Q * dt**2 * (
        0.5 * om[:-1, None] ** 2 + g * mu0[:-1] * np.abs(om[:-1, None]) / v0[:-1, None])
    m_ed = g * dt * (r.mu[:-1, 1:] * ds[:, 1:] + mu0[:-1] * ds[:, [0]]) + Q * d2om[:-1, None] + Q * dt**2 * (
        np.abs(om[:-1, None]) * np.abs(om_dot[:-1, None]) + np.abs(om[:-1, None]) ** 3)
    # regressor changes over the step, per follower: |d s_n|, |d s_0|, |d v_n|, |d v_0|
    dvn = np.linalg.norm(np.diff(r.v_m_s[:, 1:], axis=0), axis=-1)
    dv0 = np.linalg.norm(np.diff(r.v_m_s[:, [0]], axis=0), axis=-1)
    truth = np.stack([r.mu[:, 1:], np.broadcast_to(mu0, r.mu[:, 1:].shape), r.beta_s_per_m[:, 1:],
                      np.broadcast_to(r.beta_s_per_m[:, [0]], r.mu[:, 1:].shape)], axis=2)
    tilde = np.abs(truth[..., None] - th).max(axis=-1)  # (T, F, 4), max over X, Y
    dphi = np.stack([ds[:, 1:], np.broadcast_to(ds[:, [0]], dvn.shape), dvn,
                     np.broadcast_to(dv0, dvn.shape)], axis=2)
    m_th = g * dt * sigma[:-1] * (tilde[:-1] * dphi).sum(-1)
    local = grad_e[:-1] * m_e + sigma[:-1] * m_ed + m_th
    # round-off of V_{k+1} - V_k: V's sensitivities (grad_e V, sigma, g theta_tilde) times the
    # round-off of its inputs (e = r0 - rn + q from positions of size R, e_dot from speeds,
    # theta_tilde = truth - theta), a few ulp each, at both time levels
    eps = np.finfo(float).eps
    R = np.abs(r.xy_m).max(axis=(1, 2))[:, None] + Q
    vmax = np.abs(r.v_m_s).max(axis=(1, 2))[:, None] + Q * np.abs(om)[:, None]
    est_sens = g * (np.abs(truth[..., None] - th) * (np.abs(th) + 0.3)).sum(axis=(-1, -2))
    roundoff = 8.0 * eps * (np.abs(V) + grad_e * R + sigma * vmax + est_sens)
    bound = dt * r.lyapunov_rate[:-1] + second + safety * local + roundoff[:-1] + roundoff[1:]
    valid = ~np.any(np.diff(r.zone, axis=0) != 0, axis=1)
    return dV, bound, valid
