"""The closed loop: plant + leader PI + followers' adaptive laws + monitors.

This small module wires the pieces; the laws live in :mod:`rover_mj.laws`, the
MuJoCo side in :mod:`rover_mj.plant`. Followers get the leader's state only
through a :class:`~rover_mj.channels.Channel` of
:class:`~rover_mj.channels.LeaderState` messages.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .channels import Channel, LeaderState
from .formations import rigid_q, slots
from .laws.follower import (
    estimator_rates,
    estimators,
    follower_adaptive,
    formation_error,
    lyapunov,
    tracking_errors,
)
from .laws.leader import leader_pi
from .laws.saturation import saturate_norm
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


class Simulation:
    """One fleet on one terrain, stepped with the paper's controllers."""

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
        self.integral = np.zeros((1, 2))
        fol = rovers[1:]
        self.k = np.array([r.k_s2 for r in fol])
        self.c = np.array([r.c_s1 for r in fol])
        self.p = np.array([r.p_s1 for r in fol])
        self.estimate = np.array([r.estimate for r in fol], dtype=bool)
        self.theta = np.zeros((self.nf, 4, 2))
        self.theta[:, 0:2, :] = np.array([r.mu_hat0 for r in fol])[:, None, None]
        self.theta[:, 2:4, :] = np.array([r.beta_hat0_s_per_m for r in fol])[:, None, None]
        self.leader_of = np.zeros(self.nf, dtype=np.int64)  # fleet leader index per follower
        self.timeline = Timeline(sc)
        self.shaper = CommandShaper(sc.shaping.accel_m_s2, sc.shaping.turn_ramp_s,
                                    np.deg2rad(lead.start_heading_deg))
        self.formation = sc.formation
        self.q_n, self.q_s = slots(self.formation, self.nf)
        self.to_followers: Channel[LeaderState] = Channel()
        self._omega0_prev = 0.0
        self.f_desired = np.zeros((n, 2))

    def _leader_sense(self, f0: np.ndarray, v0: np.ndarray, psi0: float) -> tuple[float, float]:
        n0 = np.array([-np.sin(psi0), np.cos(psi0)])
        speed = max(float(np.hypot(*v0)), OMEGA_SPEED_GUARD_M_S)
        omega0 = float(f0 @ n0) / speed  # lateral acceleration / speed (lateral force dropped)
        omega0_dot = (omega0 - self._omega0_prev) / self.dt
        self._omega0_prev = omega0
        return omega0, omega0_dot

    def run(self, duration_s: float | None = None, log_every: int = 1) -> Result:
        """Run for ``duration_s`` (default: the scenario's) and return the log."""
        sc, plant, dt, g = self.sc, self.plant, self.dt, self.g
        total = sc.total_duration_s() if duration_s is None else duration_s
        steps = int(round(total / dt))
        rows = steps // log_every + 1
        n, nf = self.n, self.nf
        log = Result(
            names=plant.names, t_s=np.zeros(rows), xy_m=np.zeros((rows, n, 2)),
            v_m_s=np.zeros((rows, n, 2)), heading_rad=np.zeros((rows, n)),
            f_desired_n=np.zeros((rows, n, 2)), f_applied_n=np.zeros((rows, n, 2)),
            saturated=np.zeros((rows, n), bool), mu=np.zeros((rows, n)),
            beta_s_per_m=np.zeros((rows, n)), zone=np.zeros((rows, n), np.int32),
            e_m=np.zeros((rows, nf, 2)), e_dot_m_s=np.zeros((rows, nf, 2)),
            theta=np.zeros((rows, nf, 4, 2)), estimating=np.zeros((rows, nf), bool),
            lyapunov=np.zeros((rows, nf)), lyapunov_rate=np.zeros((rows, nf)),
            formation_error=np.zeros(rows), v_cmd_m_s=np.zeros(rows),
            omega_cmd_rad_s=np.zeros(rows), psi_cmd_rad=np.zeros(rows),
            v_mission_m_s=np.zeros(rows), omega_mission_rad_s=np.zeros(rows),
            phase=np.zeros(rows, np.int32), zone_names=self.terrain.zone_names(),
        )
        size = np.array([max(float(np.max(np.hypot(self.q_n, self.q_s))), 1e-9)]) if nf else np.ones(1)
        fleet_of = np.zeros(nf, dtype=np.int64)
        mass_f = self.mass[1:]
        row = 0
        for k in range(steps + 1):
            obs = plant.observe()
            t = obs.t_s
            seg = self.timeline.at(t)
            if seg is not None and seg.formation is not self.formation:
                self.formation = seg.formation
                self.q_n, self.q_s = slots(self.formation, nf)
                size[0] = max(float(np.max(np.hypot(self.q_n, self.q_s))), 1e-9)
            v_t = seg.speed_m_s if seg is not None else 0.0
            w_t = seg.turn_rate_rad_s if seg is not None else 0.0
            v_cmd, w_cmd, psi_cmd = self.shaper.step(t, dt, v_t, w_t)
            # leader: PI on velocity (Eqs. 26-29), saturation (Eq. 30)
            f0d, self.integral, _ = leader_pi(
                np.array([v_cmd]), np.array([psi_cmd]), obs.v_m_s[:1], self.integral,
                self.k_p, self.k_i, self.fmax[:1] / self.mass[:1], dt)
            f0, _ = saturate_norm(f0d, self.fmax[:1] / self.mass[:1])
            omega0, omega0_dot = self._leader_sense(f0[0], obs.v_m_s[0], float(obs.heading_rad[0]))
            self.to_followers.send(LeaderState(
                t, obs.xy_m[:1].copy(), obs.v_m_s[:1].copy(), f0, obs.heading_rad[:1].copy(),
                np.array([omega0]), np.array([omega0_dot]), self.q_n, self.q_s), t)
            msg = self.to_followers.receive(t)
            self.f_desired[0] = f0d[0] * self.mass[0]
            if nf:
                li = self.leader_of
                psi0 = msg.psi0_rad[li]
                s0 = np.stack([np.cos(psi0), np.sin(psi0)], axis=1)
                q, q_d, q_dd = rigid_q(msg.q_n_m, msg.q_s_m, psi0, msg.omega0_rad_s[li],
                                       msg.omega0_dot_rad_s2[li])
                r0, v0 = msg.r0_m[li], msg.v0_m_s[li]
                rn, vn = obs.xy_m[1:], obs.v_m_s[1:]
                psin = obs.heading_rad[1:]
                sn = np.stack([np.cos(psin), np.sin(psin)], axis=1)
                e, e_dot = tracking_errors(r0, v0, rn, vn, q, q_d)
                fnd = follower_adaptive(msg.f0_n_kg[li], s0, v0, sn, vn, e, e_dot, q_dd,
                                        self.theta, self.k, self.c, g)
                self.f_desired[1:] = fnd * mass_f[:, None]
            log_now = k % log_every == 0
            if log_now:
                log.t_s[row] = t
                log.xy_m[row] = obs.xy_m
                log.v_m_s[row] = obs.v_m_s
                log.heading_rad[row] = obs.heading_rad
                log.mu[row] = obs.mu
                log.beta_s_per_m[row] = obs.beta_s_per_m
                log.zone[row] = obs.zone
                log.f_desired_n[row] = self.f_desired
                log.v_cmd_m_s[row], log.omega_cmd_rad_s[row], log.psi_cmd_rad[row] = v_cmd, w_cmd, psi_cmd
                log.v_mission_m_s[row], log.omega_mission_rad_s[row] = v_t, w_t
                log.phase[row] = seg.index if seg is not None else -1
                if nf:
                    log.e_m[row], log.e_dot_m_s[row] = e, e_dot
                    log.theta[row] = self.theta
                    log.formation_error[row] = formation_error(e, fleet_of, size)[0]
                    li = self.leader_of
                    v_l, v_l_dot = lyapunov(e, e_dot, self.theta, obs.mu[1:], obs.mu[li],
                                            obs.beta_s_per_m[1:], obs.beta_s_per_m[li],
                                            self.k, self.c, self.p, g)
                    log.lyapunov[row], log.lyapunov_rate[row] = v_l, v_l_dot
            if k == steps:
                if log_now:
                    log.f_applied_n[row] = self.f_desired
                    log.saturated[row] = False
                    row += 1
                break
            sat = plant.step(self.f_desired)
            if nf:
                frozen = sat[1:] | ~self.estimate
                rates = estimator_rates(e, e_dot, self.p, s0, v0, sn, vn)
                self.theta = estimators(self.theta, rates, frozen, dt)
            if log_now:
                log.f_applied_n[row] = plant.f_applied_n
                log.saturated[row] = sat
                if nf:
                    log.estimating[row] = ~frozen
                row += 1
        return log
