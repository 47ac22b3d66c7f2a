"""The closed loop: plant + leader PI + followers' adaptive laws + monitors.

This small module wires the pieces; the laws live in :mod:`rover_mj.laws`, the
MuJoCo side in :mod:`rover_mj.plant`. Followers get the leader's state only
through a :class:`~rover_mj.channels.Channel` of
:class:`~rover_mj.channels.LeaderState` messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .channels import Channel, LeaderState
from .formations import rigid_q, slots
from .laws._jit import njit
from .laws.follower import (
    estimator_rates,
    estimators,
    follower_adaptive,
    lyapunov,
    tracking_errors,
)
from .laws.leader import leader_pi
from .laws.saturation import saturate_norm_into
from .mission import CommandShaper, Timeline
from .plant import Plant
from .scenario import Scenario
from .terrain import TerrainMap, load_terrain_map, uniform_terrain

#: below this speed the leader's turn rate f0.n0 / v0 is computed with v0 = this (m/s)
OMEGA_SPEED_GUARD_M_S = 0.05


def terrain_of(sc: Scenario) -> TerrainMap:
    """The scenario's terrain map (uniform when it names none)."""
    path = sc.terrain_path()
    if path is None:
        return uniform_terrain(sc.uniform_mu, sc.uniform_beta_s_per_m)
    return load_terrain_map(path)


@dataclass
class Result:
    """Everything a run logged, one row per logged step. Shapes: T steps, N rovers, F followers."""

    names: tuple[str, ...]
    t_s: np.ndarray  # (T,)
    xy_m: np.ndarray  # (T, N, 2)
    v_m_s: np.ndarray  # (T, N, 2)
    heading_rad: np.ndarray  # (T, N)
    f_desired_n: np.ndarray  # (T, N, 2) before saturation
    f_applied_n: np.ndarray  # (T, N, 2) delivered
    saturated: np.ndarray  # (T, N) bool
    mu: np.ndarray  # (T, N) true terrain
    beta_s_per_m: np.ndarray  # (T, N)
    zone: np.ndarray  # (T, N) int
    e_m: np.ndarray  # (T, F, 2) tracking error e_n (Eq. 32)
    e_dot_m_s: np.ndarray  # (T, F, 2) (Eq. 33)
    theta: np.ndarray  # (T, F, 4, 2) estimates (mu_n, mu_0n, beta_n, beta_0n) x (X, Y)
    estimating: np.ndarray  # (T, F) bool: estimates integrating this step
    lyapunov: np.ndarray  # (T, F) V_n (Eq. 54)
    lyapunov_rate: np.ndarray  # (T, F) analytic V_n-dot (Eq. 59)
    formation_error: np.ndarray  # (T,) Eq. 36, fraction
    v_cmd_m_s: np.ndarray  # (T,) shaped v_0d
    omega_cmd_rad_s: np.ndarray  # (T,) shaped omega_0d
    psi_cmd_rad: np.ndarray  # (T,) psi_0d
    v_mission_m_s: np.ndarray  # (T,) mission target speed (unshaped)
    omega_mission_rad_s: np.ndarray  # (T,) mission target turn rate (unshaped)
    phase: np.ndarray  # (T,) int phase index (-1 after the last)
    zone_names: tuple[str, ...] = field(default=())

    def speed_m_s(self) -> np.ndarray:
        """(T, N) speeds."""
        return np.hypot(self.v_m_s[..., 0], self.v_m_s[..., 1])


@njit
def _leader_kernel(v_cmd: float, psi_cmd: float, v0: np.ndarray, psi0: float,
                   integral: np.ndarray, k_p: np.ndarray, k_i: np.ndarray,
                   f_max_per_kg: np.ndarray, dt: float, omega_prev: float,
                   f0d_out: np.ndarray, f0_out: np.ndarray) -> tuple[float, float]:
    """Leader PI (Eqs. 26-30) and the leader's sensing of its own turn rate.

    Writes f_0d and f_0 (after saturation) per unit mass into (1, 2) outputs and the
    integral in place; returns (omega_0, omega_0_dot).
    """
    f0d, integral_new, _ = leader_pi(np.array([v_cmd]), np.array([psi_cmd]), v0, integral,
                                     k_p, k_i, f_max_per_kg, dt)
    integral[:, :] = integral_new
    f0d_out[:, :] = f0d
    sat = np.empty(1, dtype=np.bool_)
    saturate_norm_into(f0d, f_max_per_kg, f0_out, sat)  # F_0 = sat{m f_0d, F_0^max} u_0 (Eq. 30)
    speed = max(math.hypot(v0[0, 0], v0[0, 1]), OMEGA_SPEED_GUARD_M_S)
    # omega_0 = f_0 . n_0 / v_0: lateral acceleration over speed (lateral force dropped)
    omega0 = (-f0_out[0, 0] * math.sin(psi0) + f0_out[0, 1] * math.cos(psi0)) / speed
    return omega0, (omega0 - omega_prev) / dt  # omega_0_dot: backward difference


@njit
def _follower_kernel(r0: np.ndarray, v0: np.ndarray, f0: np.ndarray, psi0: np.ndarray,
                     omega0: np.ndarray, omega0_dot: np.ndarray, q_n: np.ndarray, q_s: np.ndarray,
                     rn: np.ndarray, vn: np.ndarray, psin: np.ndarray, theta: np.ndarray,
                     k: np.ndarray, c: np.ndarray, p: np.ndarray, g: float,
                     mu_n: np.ndarray, mu_0: np.ndarray, beta_n: np.ndarray, beta_0: np.ndarray,
                     f_nd_out: np.ndarray, e_out: np.ndarray, e_dot_out: np.ndarray,
                     v_out: np.ndarray, v_dot_out: np.ndarray, rates_out: np.ndarray) -> float:
    """Followers' law (Eq. 38) from a received leader message and their own sensing.

    Writes f_nd (F, 2, per unit mass), e, e_dot, V, V_dot and the estimator rates
    (Eqs. 45-48, applied after the step once saturation is known); returns the
    formation error sum_n |e_n| (not yet divided by L, Eq. 36).
    """
    q, q_d, q_dd = rigid_q(q_n, q_s, psi0, omega0, omega0_dot)
    e, e_dot = tracking_errors(r0, v0, rn, vn, q, q_d)
    s0 = np.empty((1, 2))
    s0[0, 0], s0[0, 1] = math.cos(psi0[0]), math.sin(psi0[0])
    sn = np.empty_like(vn)
    for f in range(sn.shape[0]):
        sn[f, 0], sn[f, 1] = math.cos(psin[f]), math.sin(psin[f])
    f_nd_out[:, :] = follower_adaptive(f0, s0, v0, sn, vn, e, e_dot, q_dd, theta, k, c, g)
    rates_out[:, :, :] = estimator_rates(e, e_dot, p, s0, v0, sn, vn)
    v, v_dot = lyapunov(e, e_dot, theta, mu_n, mu_0, beta_n, beta_0, k, c, p, g)
    e_out[:, :] = e
    e_dot_out[:, :] = e_dot
    v_out[:] = v
    v_dot_out[:] = v_dot
    total = 0.0
    for f in range(e.shape[0]):
        total += math.hypot(e[f, 0], e[f, 1])
    return total


@njit
def _estimate_kernel(theta: np.ndarray, rates: np.ndarray, frozen: np.ndarray, dt: float) -> None:
    """theta <- estimators(theta, rates, frozen, dt), in place."""
    theta[:, :, :] = estimators(theta, rates, frozen, dt)


class Simulation:
    """One fleet on one terrain, stepped with the paper's controllers.

    ``step()`` advances one control step; after it the attributes below hold that
    step's values (the monitors are computed every step, logged or not):
    ``e``, ``e_dot`` (F, 2), ``V``, ``V_dot`` (F,), ``e_formation`` (float),
    ``f_desired`` (N, 2), ``saturated`` (N,), ``estimating`` (F,), ``theta`` (F, 4, 2).
    """

    def __init__(self, scenario: Scenario, terrain: TerrainMap | None = None) -> None:
        self.sc = sc = scenario
        self.terrain = terrain if terrain is not None else terrain_of(sc)
        self.plant = Plant.from_scenario(sc, self.terrain)
        n = self.plant.n
        self.n, self.nf = n, n - 1
        self.dt = sc.physics.dt_s
        self.g = sc.physics.g_m_s2
        rovers = sc.rovers
        self.mass = self.plant.mass_kg
        self.fmax = self.plant.f_max_n
        lead = rovers[0]
        self.k_p = np.array([lead.k_p_s1])
        self.k_i = np.array([lead.k_i_s2])
        self.fmax_per_kg0 = self.fmax[:1] / self.mass[:1]
        self.integral = np.zeros((1, 2))
        fol = rovers[1:]
        self.k = np.array([r.k_s2 for r in fol])
        self.c = np.array([r.c_s1 for r in fol])
        self.p = np.array([r.p_s1 for r in fol])
        self.no_estimate = ~np.array([r.estimate for r in fol], dtype=bool)
        self.theta = np.zeros((self.nf, 4, 2))
        self.theta[:, 0:2, :] = np.array([r.mu_hat0 for r in fol])[:, None, None]
        self.theta[:, 2:4, :] = np.array([r.beta_hat0_s_per_m for r in fol])[:, None, None]
        # leader of each follower: one fleet here, so leader arrays (1, ...) broadcast
        self.leader_of = slice(0, 1)
        self.timeline = Timeline(sc)
        self.shaper = CommandShaper(sc.shaping.accel_m_s2, sc.shaping.turn_ramp_s,
                                    np.deg2rad(lead.start_heading_deg))
        self.formation = None
        self.segment = None
        self.q_n = self.q_s = np.zeros(self.nf)
        self.size_m = 1.0
        self.to_followers: Channel[LeaderState] = Channel()
        self._omega0_prev = 0.0
        self._mass_f = self.mass[1:, None]
        self.f_desired = np.zeros((n, 2))
        self.e = np.zeros((self.nf, 2))
        self.e_dot = np.zeros((self.nf, 2))
        self.V = np.zeros(self.nf)
        self.V_dot = np.zeros(self.nf)
        self.e_formation = 0.0
        self.saturated = np.zeros(n, dtype=bool)
        self.estimating = np.zeros(self.nf, dtype=bool)
        self._f0d = np.zeros((1, 2))
        self._f0 = np.zeros((1, 2))
        self._f_nd = np.zeros((self.nf, 2))
        self._rates = np.zeros((self.nf, 4, 2))
        self._frozen = np.zeros(self.nf, dtype=bool)
        self.commands = (0.0, 0.0, 0.0)  # shaped (v_0d, omega_0d, psi_0d)
        self.targets = (0.0, 0.0)  # mission (v_0d, omega_0d) before shaping

    def _set_formation(self, formation) -> None:
        self.formation = formation
        self.q_n, self.q_s = slots(formation, self.nf)
        self.size_m = max(float(np.max(np.hypot(self.q_n, self.q_s))), 1e-9) if self.nf else 1.0

    def step(self) -> None:
        """One control step: observe, command, control, actuate, integrate, monitor."""
        plant, dt = self.plant, self.dt
        obs = plant.observe()
        t = obs.t_s
        seg = self.timeline.at(t)
        if seg is not self.segment:
            self.segment = seg
            formation = seg.formation if seg is not None else self.formation
            if formation is not self.formation:
                self._set_formation(formation)
        v_t, w_t = (seg.speed_m_s, seg.turn_rate_rad_s) if seg is not None else (0.0, 0.0)
        self.targets = (v_t, w_t)
        v_cmd, _, psi_cmd = self.commands = self.shaper.step(t, dt, v_t, w_t)
        # leader: PI on velocity (Eqs. 26-29), saturation (Eq. 30), own turn rate
        omega0, omega0_dot = _leader_kernel(
            v_cmd, psi_cmd, obs.v_m_s[:1], float(obs.heading_rad[0]), self.integral, self.k_p,
            self.k_i, self.fmax_per_kg0, dt, self._omega0_prev, self._f0d, self._f0)
        self._omega0_prev = omega0
        self.to_followers.send(LeaderState(
            t, obs.xy_m[:1].copy(), obs.v_m_s[:1].copy(), self._f0.copy(),
            obs.heading_rad[:1].copy(), np.array([omega0]), np.array([omega0_dot]),
            self.q_n, self.q_s), t)
        np.multiply(self._f0d, self.mass[:1, None], out=self.f_desired[:1])
        if self.nf:
            msg = self.to_followers.receive(t)  # followers see only the message
            total = _follower_kernel(
                msg.r0_m, msg.v0_m_s, msg.f0_n_kg, msg.psi0_rad, msg.omega0_rad_s,
                msg.omega0_dot_rad_s2, msg.q_n_m, msg.q_s_m, obs.xy_m[1:], obs.v_m_s[1:],
                obs.heading_rad[1:], self.theta, self.k, self.c, self.p, self.g, obs.mu[1:],
                obs.mu[:1], obs.beta_s_per_m[1:], obs.beta_s_per_m[:1], self._f_nd, self.e,
                self.e_dot, self.V, self.V_dot, self._rates)
            self.e_formation = total / self.size_m  # Eq. 36
            np.multiply(self._f_nd, self._mass_f, out=self.f_desired[1:])
        sat = plant.step(self.f_desired)
        self.saturated = sat
        if self.nf:
            np.logical_or(sat[1:], self.no_estimate, out=self._frozen)  # halted (Sec. VI.A)
            np.logical_not(self._frozen, out=self.estimating)
            _estimate_kernel(self.theta, self._rates, self._frozen, dt)

    def run(self, duration_s: float | None = None, log_every: int = 1) -> Result:
        """Run for ``duration_s`` (default: the scenario's) and return the log.

        Row i holds the state observed at t_i, the commands and forces computed from
        it, and the estimates used in that step.
        """
        sc, plant = self.sc, self.plant
        total = sc.total_duration_s() if duration_s is None else duration_s
        steps = int(round(total / self.dt))
        rows = (steps - 1) // log_every + 1 if steps else 0
        n, nf = self.n, self.nf
        z = np.zeros
        log = Result(
            names=plant.names, t_s=z(rows), xy_m=z((rows, n, 2)), v_m_s=z((rows, n, 2)),
            heading_rad=z((rows, n)), f_desired_n=z((rows, n, 2)), f_applied_n=z((rows, n, 2)),
            saturated=z((rows, n), bool), mu=z((rows, n)), beta_s_per_m=z((rows, n)),
            zone=z((rows, n), np.int32), e_m=z((rows, nf, 2)), e_dot_m_s=z((rows, nf, 2)),
            theta=z((rows, nf, 4, 2)), estimating=z((rows, nf), bool), lyapunov=z((rows, nf)),
            lyapunov_rate=z((rows, nf)), formation_error=z(rows), v_cmd_m_s=z(rows),
            omega_cmd_rad_s=z(rows), psi_cmd_rad=z(rows), v_mission_m_s=z(rows),
            omega_mission_rad_s=z(rows), phase=z(rows, np.int32),
            zone_names=self.terrain.zone_names(),
        )
        row = 0
        for k in range(steps):
            logging = k % log_every == 0
            if logging:  # the observation this step acts on
                obs = plant.observe()
                log.t_s[row] = obs.t_s
                log.xy_m[row] = obs.xy_m
                log.v_m_s[row] = obs.v_m_s
                log.heading_rad[row] = obs.heading_rad
                log.mu[row] = obs.mu
                log.beta_s_per_m[row] = obs.beta_s_per_m
                log.zone[row] = obs.zone
            theta_used = self.theta
            self.step()
            if logging:
                log.f_desired_n[row] = self.f_desired
                log.f_applied_n[row] = plant.f_applied_n
                log.saturated[row] = self.saturated
                log.v_cmd_m_s[row], log.omega_cmd_rad_s[row], log.psi_cmd_rad[row] = self.commands
                log.v_mission_m_s[row], log.omega_mission_rad_s[row] = self.targets
                log.phase[row] = self.segment.index if self.segment is not None else -1
                if nf:
                    log.e_m[row], log.e_dot_m_s[row] = self.e, self.e_dot
                    log.theta[row] = theta_used
                    log.estimating[row] = self.estimating
                    log.formation_error[row] = self.e_formation
                    log.lyapunov[row], log.lyapunov_rate[row] = self.V, self.V_dot
                row += 1
        return log
