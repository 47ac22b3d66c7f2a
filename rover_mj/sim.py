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
from .laws.follower import (
    estimator_rates,
    estimators,
    follower_adaptive,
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
        self.commands = (0.0, 0.0, 0.0)  # shaped (v_0d, omega_0d, psi_0d)
        self.targets = (0.0, 0.0)  # mission (v_0d, omega_0d) before shaping

    def _set_formation(self, formation) -> None:
        self.formation = formation
        self.q_n, self.q_s = slots(formation, self.nf)
        self.size_m = max(float(np.max(np.hypot(self.q_n, self.q_s))), 1e-9) if self.nf else 1.0

    def _leader_sense(self, f0: np.ndarray, v0: np.ndarray, psi0: float) -> tuple[float, float]:
        speed = max(math.hypot(v0[0], v0[1]), OMEGA_SPEED_GUARD_M_S)
        # omega_0 = f_0 . n_0 / v_0: lateral acceleration over speed (lateral force dropped)
        omega0 = (-f0[0] * math.sin(psi0) + f0[1] * math.cos(psi0)) / speed
        omega0_dot = (omega0 - self._omega0_prev) / self.dt  # backward difference
        self._omega0_prev = omega0
        return omega0, omega0_dot

    def step(self) -> None:
        """One control step: observe, command, control, actuate, integrate, monitor."""
        plant, dt, g = self.plant, self.dt, self.g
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
        v_cmd, w_cmd, psi_cmd = self.commands = self.shaper.step(t, dt, v_t, w_t)
        # leader: PI on velocity (Eqs. 26-29), saturation (Eq. 30)
        f0d, self.integral, _ = leader_pi(
            np.array([v_cmd]), np.array([psi_cmd]), obs.v_m_s[:1], self.integral,
            self.k_p, self.k_i, self.fmax_per_kg0, dt)
        f0, _ = saturate_norm(f0d, self.fmax_per_kg0)
        omega0, omega0_dot = self._leader_sense(f0[0], obs.v_m_s[0], float(obs.heading_rad[0]))
        self.to_followers.send(LeaderState(
            t, obs.xy_m[:1].copy(), obs.v_m_s[:1].copy(), f0, obs.heading_rad[:1].copy(),
            np.array([omega0]), np.array([omega0_dot]), self.q_n, self.q_s), t)
        self.f_desired[0] = f0d[0] * self.mass[0]
        if self.nf:
            msg = self.to_followers.receive(t)  # followers see only the message
            li = self.leader_of
            psi0 = msg.psi0_rad[li]
            s0 = np.array([[math.cos(psi0[0]), math.sin(psi0[0])]])
            q, q_d, q_dd = rigid_q(msg.q_n_m, msg.q_s_m, psi0, msg.omega0_rad_s[li],
                                   msg.omega0_dot_rad_s2[li])
            r0, v0 = msg.r0_m[li], msg.v0_m_s[li]
            rn, vn = obs.xy_m[1:], obs.v_m_s[1:]
            psin = obs.heading_rad[1:]
            sn = np.empty_like(vn)
            np.cos(psin, out=sn[:, 0])
            np.sin(psin, out=sn[:, 1])
            e, e_dot = tracking_errors(r0, v0, rn, vn, q, q_d)
            fnd = follower_adaptive(msg.f0_n_kg[li], s0, v0, sn, vn, e, e_dot, q_dd,
                                    self.theta, self.k, self.c, g)
            np.multiply(fnd, self._mass_f, out=self.f_desired[1:])
            # monitors (Eqs. 36, 54-55, 59), from the truth under follower and leader
            self.e, self.e_dot = e, e_dot
            self.e_formation = float(np.hypot(e[:, 0], e[:, 1]).sum()) / self.size_m
            self.V, self.V_dot = lyapunov(e, e_dot, self.theta, obs.mu[1:], obs.mu[li],
                                          obs.beta_s_per_m[1:], obs.beta_s_per_m[li],
                                          self.k, self.c, self.p, g)
        sat = plant.step(self.f_desired)
        self.saturated = sat
        if self.nf:
            frozen = sat[1:] | self.no_estimate  # halted while saturated (Sec. VI.A)
            self.estimating = ~frozen
            rates = estimator_rates(e, e_dot, self.p, s0, v0, sn, vn)
            self.theta = estimators(self.theta, rates, frozen, dt)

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
