"""Followers' direct adaptive law (Eq. 38) and estimators (Eqs. 45-48), over F followers.

Estimates are kept as an (F, 4, 2) array ``theta``: index 0 mu_hat_n, 1 mu_hat_0n,
2 beta_hat_n, 3 beta_hat_0n; last axis the inertial direction j = X, Y (Eq. 40).

The paper's lateral-force terms (omega_0 v_0 n_0 - omega_n v_n n_n in Eq. 38)
are dropped together with the plant's lateral force (Eq. 15): see docs/physics.md.

Arrays of the leader's quantities are per follower, (F, ...), or (1, ...) for one
leader shared by all followers.
"""

from __future__ import annotations

import numpy as np

from ._jit import njit, njit_hot, njit_inline
from .planar import norm2

MU_N, MU_0N, BETA_N, BETA_0N = 0, 1, 2, 3
#: robust modifications of the estimators (docs/robust-adaptation.md), per follower
ADAPTATION = {"none": 0, "projection": 1, "sigma": 2, "dead_zone": 3}
ADAPT_NONE, ADAPT_PROJECTION, ADAPT_SIGMA, ADAPT_DEAD_ZONE = 0, 1, 2, 3


@njit_hot
def _row(a: np.ndarray, f: int) -> int:
    """Row of a leader-side array for follower f ((1, ...) arrays broadcast)."""
    return 0 if a.shape[0] == 1 else f


@njit
def tracking_errors(r0: np.ndarray, v0: np.ndarray, rn: np.ndarray, vn: np.ndarray,
                    q: np.ndarray, q_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """e_n and e_n-dot, (F, 2) each (m, m/s)."""
    e = np.empty((rn.shape[0], 2))
    e_dot = np.empty((rn.shape[0], 2))
    tracking_errors_into(r0, v0, rn, vn, q, q_dot, e, e_dot)
    return e, e_dot


@njit_hot
def tracking_errors_into(r0: np.ndarray, v0: np.ndarray, rn: np.ndarray, vn: np.ndarray,
                         q: np.ndarray, q_dot: np.ndarray, e: np.ndarray,
                         e_dot: np.ndarray) -> None:
    """:func:`tracking_errors` into ``e``, ``e_dot`` (F, 2) (no allocation: the fleet loop)."""
    for f in range(rn.shape[0]):
        i = _row(r0, f)
        for j in range(2):
            e[f, j] = r0[i, j] - rn[f, j] + q[f, j]  # e_n = r_0 - r_n + q_n   (Eq. 32)
            e_dot[f, j] = v0[i, j] - vn[f, j] + q_dot[f, j]  # v_0 - v_n + q_n_dot   (Eq. 33)


@njit
def follower_adaptive(
    f0: np.ndarray,
    s0: np.ndarray,
    v0: np.ndarray,
    sn: np.ndarray,
    vn: np.ndarray,
    e: np.ndarray,
    e_dot: np.ndarray,
    q_dd: np.ndarray,
    theta: np.ndarray,
    k: np.ndarray,
    c: np.ndarray,
    g: float,
) -> np.ndarray:
    """Desired control force per unit mass f_nd (F, 2), in N/kg (Eq. 38, lateral terms dropped).

    Args:
        f0: (F, 2) leader's force per unit mass after saturation, as received.
        s0, v0: (F, 2) leader's heading vector and velocity, as received.
        sn, vn: (F, 2) follower's own heading vector and velocity.
        e, e_dot: (F, 2) tracking errors (Eqs. 32-33).
        q_dd: (F, 2) second derivative of the separation vector.
        theta: (F, 4, 2) estimates (see module doc).
        k, c: (F,) gains k_n (1/s^2), c_n (1/s).
        g: gravity (m/s^2).
    """
    f_nd = np.empty((e.shape[0], 2))
    follower_adaptive_into(f0, s0, v0, sn, vn, e, e_dot, q_dd, theta, k, c, g, f_nd)
    return f_nd


@njit_hot
def follower_adaptive_into(f0: np.ndarray, s0: np.ndarray, v0: np.ndarray, sn: np.ndarray,
                           vn: np.ndarray, e: np.ndarray, e_dot: np.ndarray, q_dd: np.ndarray,
                           theta: np.ndarray, k: np.ndarray, c: np.ndarray, g: float,
                           f_nd: np.ndarray) -> None:
    """:func:`follower_adaptive` into ``f_nd`` (F, 2)."""
    for f in range(e.shape[0]):
        i = _row(s0, f)
        for j in range(2):
            # (M_n s_n - M_0n s_0 + B_n v_n - B_0n v_0) g, diagonal estimate matrices (Eq. 40)
            friction = (theta[f, MU_N, j] * sn[f, j] - theta[f, MU_0N, j] * s0[i, j]
                        + theta[f, BETA_N, j] * vn[f, j] - theta[f, BETA_0N, j] * v0[i, j]) * g
            # f_nd = f_0 + friction + q_dd + c_n e_dot + k_n e   (Eq. 38)
            f_nd[f, j] = (f0[i, j] + friction + q_dd[f, j] + c[f] * e_dot[f, j]
                          + k[f] * e[f, j])


@njit
def estimator_rates(e: np.ndarray, e_dot: np.ndarray, p: np.ndarray, s0: np.ndarray,
                    v0: np.ndarray, sn: np.ndarray, vn: np.ndarray) -> np.ndarray:
    """theta_dot (F, 4, 2) from Eqs. 45-48."""
    rates = np.empty((e.shape[0], 4, 2))
    estimator_rates_into(e, e_dot, p, s0, v0, sn, vn, rates)
    return rates


@njit_hot
def estimator_rates_into(e: np.ndarray, e_dot: np.ndarray, p: np.ndarray, s0: np.ndarray,
                         v0: np.ndarray, sn: np.ndarray, vn: np.ndarray,
                         rates: np.ndarray) -> None:
    """:func:`estimator_rates` into ``rates`` (F, 4, 2)."""
    for f in range(e.shape[0]):
        i = _row(s0, f)
        for j in range(2):
            sigma = e_dot[f, j] + p[f] * e[f, j]  # [e_dot_nj + p_n e_nj]
            rates[f, MU_N, j] = sigma * sn[f, j]  # mu_hat_nj_dot = sigma (cos, sin psi_n)_j (Eq. 45)
            rates[f, MU_0N, j] = -sigma * s0[i, j]  # mu_hat_0nj_dot = -sigma (cos, sin psi_0)_j (46)
            rates[f, BETA_N, j] = sigma * vn[f, j]  # beta_hat_nj_dot = sigma v_nj   (Eq. 47)
            rates[f, BETA_0N, j] = -sigma * v0[i, j]  # beta_hat_0nj_dot = -sigma v_0j   (Eq. 48)


@njit
def estimators(theta: np.ndarray, rates: np.ndarray, frozen: np.ndarray, dt: float) -> np.ndarray:
    """Euler step of the estimates; halted where ``frozen`` (F,) (saturated, Sec. VI.A).

    Frozen estimates are returned bit-identical.
    """
    out = theta.copy()
    estimators_inplace(out, rates, frozen, dt)
    return out


@njit
def estimators_inplace(theta: np.ndarray, rates: np.ndarray, frozen: np.ndarray,
                       dt: float) -> None:
    """:func:`estimators` on ``theta`` itself (the paper's law: no robust modification)."""
    n = theta.shape[0]
    robust_estimators_inplace(theta, rates, frozen, dt, np.zeros(n, np.int64), np.zeros((n, 4)),
                              np.zeros((n, 4)), np.zeros(n), np.zeros(n), np.zeros((n, 2)))


@njit_inline
def robust_estimators_inplace(theta: np.ndarray, rates: np.ndarray, frozen: np.ndarray,
                              dt: float, mode: np.ndarray, theta_max: np.ndarray,
                              theta0: np.ndarray, sigma: np.ndarray, dead_zone_m: np.ndarray,
                              e: np.ndarray) -> None:
    """Euler step of the estimates with each follower's robust modification, in place.

    Args:
        theta, rates: (F, 4, 2) estimates and tau, their rates from Eqs. 45-48.
        frozen: (F,) halted this step (saturated, Sec. VI.A; at rest): unchanged.
        mode: (F,) ADAPT_NONE (the paper's law: :func:`estimators_inplace` exactly),
            ADAPT_PROJECTION, ADAPT_SIGMA or ADAPT_DEAD_ZONE.
        theta_max: (F, 4) projection bounds per estimate kind (mu_n, mu_0n, beta_n, beta_0n).
        theta0: (F, 4) the initial estimates (sigma-modification leaks towards them).
        sigma: (F,) leakage rate (1/s); dead_zone_m: (F,) dead-zone radius on |e_n| (m).
        e: (F, 2) the tracking error e_n of this step (m).
    """
    for f in range(theta.shape[0]):
        if frozen[f]:
            continue
        m = mode[f]
        if m == ADAPT_DEAD_ZONE and norm2(e[f, 0], e[f, 1]) <= dead_zone_m[f]:
            continue  # theta_hat_dot = 0 while |e_n| <= e_0   (dead zone)
        for a in range(4):
            for j in range(2):
                if m == ADAPT_SIGMA:
                    # theta_hat_dot = tau - sigma (theta_hat - theta_hat_0)   (sigma-modification)
                    theta[f, a, j] += (rates[f, a, j] - sigma[f] * (theta[f, a, j]
                                                                    - theta0[f, a])) * dt
                else:
                    theta[f, a, j] += rates[f, a, j] * dt  # theta_hat_dot = tau   (Eqs. 45-48)
                if m == ADAPT_PROJECTION:
                    # theta_hat <- Proj_[0, theta_max](theta_hat): the box's Euclidean projection
                    theta[f, a, j] = min(max(theta[f, a, j], 0.0), theta_max[f, a])


@njit
def lyapunov(e: np.ndarray, e_dot: np.ndarray, theta: np.ndarray, mu_n: np.ndarray,
             mu_0: np.ndarray, beta_n: np.ndarray, beta_0: np.ndarray, k: np.ndarray,
             c: np.ndarray, p: np.ndarray, g: float) -> tuple[np.ndarray, np.ndarray]:
    """V_n (Eqs. 54-55) from the true terrain, and its analytic rate (Eq. 59), both (F,).

    Args:
        mu_n, beta_n: (F,) true coefficients under each follower.
        mu_0, beta_0: (F,) or (1,) true coefficients under its leader.
    """
    v = np.empty(e.shape[0])
    v_dot = np.empty(e.shape[0])
    lyapunov_into(e, e_dot, theta, mu_n, mu_0, beta_n, beta_0, k, c, p, g, v, v_dot)
    return v, v_dot


@njit_hot
def lyapunov_into(e: np.ndarray, e_dot: np.ndarray, theta: np.ndarray, mu_n: np.ndarray,
                  mu_0: np.ndarray, beta_n: np.ndarray, beta_0: np.ndarray, k: np.ndarray,
                  c: np.ndarray, p: np.ndarray, g: float, v: np.ndarray,
                  v_dot: np.ndarray) -> None:
    """:func:`lyapunov` into ``v``, ``v_dot`` (F,)."""
    for f in range(e.shape[0]):
        i = _row(mu_0, f)
        quad = 0.0
        est = 0.0
        ee = 0.0
        dd = 0.0
        for j in range(2):
            ej, dj = e[f, j], e_dot[f, j]
            # 0.5 E_j^T Gamma E_j, Gamma = [[k + p c, p], [p, 1]]   (Eqs. 53-55)
            quad += 0.5 * ((k[f] + p[f] * c[f]) * ej * ej + 2.0 * p[f] * ej * dj + dj * dj)
            # squared estimate errors, M_tilde = mu I - M_hat, ...   (Eqs. 41-44)
            est += ((mu_n[f] - theta[f, MU_N, j]) ** 2 + (mu_0[i] - theta[f, MU_0N, j]) ** 2
                    + (beta_n[f] - theta[f, BETA_N, j]) ** 2
                    + (beta_0[i] - theta[f, BETA_0N, j]) ** 2)
            ee += ej * ej
            dd += dj * dj
        v[f] = quad + 0.5 * g * est  # V_n = sum_j V_nj   (Eq. 54)
        v_dot[f] = -(c[f] - p[f]) * dd - k[f] * p[f] * ee  # (Eq. 59)


@njit
def formation_error(e: np.ndarray, fleet_of: np.ndarray, size_m: np.ndarray) -> np.ndarray:
    """e_formation = sum_n |e_n| / L per fleet (Eqs. 36-37), a fraction.

    Args:
        e: (F, 2) follower errors; fleet_of: (F,) fleet index; size_m: (K,) L = max Q_n.
    """
    total = np.zeros(size_m.shape[0])
    for f in range(e.shape[0]):
        total[fleet_of[f]] += norm2(e[f, 0], e[f, 1])
    return total / size_m
