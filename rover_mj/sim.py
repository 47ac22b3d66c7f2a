"""The closed loop: plant, leader, followers, coordination and monitors.

This module wires the pieces; the laws live in :mod:`rover_mj.laws`, the
coordination rules in :mod:`rover_mj.coordination`, the MuJoCo side in
:mod:`rover_mj.plant`. Rovers talk only through channels
(:mod:`rover_mj.channels`): the leader's state reaches the followers as
:class:`LeaderState` messages, and the followers' saturation and in-formation
flags reach the leader as :class:`FollowerReport` messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .channels import Channel, FollowerReports, LeaderState, LinkBank
from .coordination import SpeedRegulator, flags_kernel, slot_mission_speed
from .formations import Ladder, LeaderPath, _path_at, formation_size_m, slot_q, slots
from .laws._jit import njit
from .laws.follower import (
    estimator_rates_into,
    estimators_inplace,
    follower_adaptive_into,
    lyapunov_into,
    tracking_errors_into,
)
from .laws.leader import leader_pi_row
from .laws.saturation import saturate_row
from .mission import CommandShaper, Mission
from .plant import Plant
from .scenario import Scenario
from .terrain import TerrainMap, load_terrain_map, uniform_terrain

#: below this speed the leader's turn rate f0.n0 / v0 is computed with v0 = this (m/s)
OMEGA_SPEED_GUARD_M_S = 0.05
#: the commanded speed factor follows the regulator's lambda down at most this fast (1/s)
LAMBDA_DROP_PER_S = 2.0


def terrain_of(sc: Scenario) -> TerrainMap:
    """The scenario's terrain map (uniform when it names none)."""
    path = sc.terrain_path()
    if path is None:
        return uniform_terrain(sc.uniform_mu, sc.uniform_beta_s_per_m)
    return load_terrain_map(path)


@dataclass
class Event:
    """Something that happened at one instant (logged to /fleet/events)."""

    t_s: float
    kind: str  # phase_start, saturation_reported, saturation_cleared, in_formation, ...
    rover: str  # rover name, or "" for the fleet
    value: float
    text: str


#: the text of each event about one rover (one wording for Simulation and the fleet loop)
ROVER_EVENT_TEXT = {
    "impassable": "{rover} cannot move on this terrain (saturated at ~0 m/s): the fleet stops",
    "collision": "{rover} touches an obstacle at {value:.2f} m/s",
    "saturation_reported": "{rover} saturated at {value:.3f} m/s",
    "saturation_cleared": "{rover} unsaturated at {value:.3f} m/s",
    "in_formation": "{rover} in formation",
    "rendezvous_stalled": ("{rover} makes no progress towards its slot ({value:.2f} m away for "
                           "{stall_s:g} s): blocked? the leader keeps waiting"),
}


def rover_event(t_s: float, kind: str, rover: str, value: float, stall_s: float = 0.0) -> Event:
    """The event ``kind`` (a key of :data:`ROVER_EVENT_TEXT`) about ``rover`` at ``t_s``;
    ``value``: its speed (m/s) or error (m), ``stall_s``: the stall time of a stall."""
    value = float(value)
    text = ROVER_EVENT_TEXT[kind].format(rover=rover, value=value, stall_s=float(stall_s))
    return Event(t_s, kind, rover, value, text)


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
    saturated: np.ndarray  # (T, N) bool, actuator saturated this step
    signal: np.ndarray  # (T, N) bool, saturation signal on (leader: local)
    mu: np.ndarray  # (T, N) true terrain
    beta_s_per_m: np.ndarray  # (T, N)
    zone: np.ndarray  # (T, N) int
    e_m: np.ndarray  # (T, F, 2) tracking error e_n (Eq. 32)
    e_dot_m_s: np.ndarray  # (T, F, 2) (Eq. 33)
    theta: np.ndarray  # (T, F, 4, 2) estimates (mu_n, mu_0n, beta_n, beta_0n) x (X, Y)
    estimating: np.ndarray  # (T, F) bool: estimates integrating this step
    in_formation: np.ndarray  # (T, F) bool: in-formation flag
    lyapunov: np.ndarray  # (T, F) V_n (Eq. 54)
    lyapunov_rate: np.ndarray  # (T, F) analytic V_n-dot (Eq. 59)
    formation_error: np.ndarray  # (T,) Eq. 36, fraction
    v_cmd_m_s: np.ndarray  # (T,) v_0d the PI gets (shaped, adapted)
    omega_cmd_rad_s: np.ndarray  # (T,) omega_0d the PI gets
    psi_cmd_rad: np.ndarray  # (T,) psi_0d
    v_mission_m_s: np.ndarray  # (T,) mission target speed (unshaped, unadapted)
    omega_mission_rad_s: np.ndarray  # (T,) mission target turn rate
    speed_factor: np.ndarray  # (T,) lambda applied to the commands (1 = mission speed)
    phase: np.ndarray  # (T,) int phase index (-1 after the last)
    q_n_m: np.ndarray  # (T, F) slot Q_N in force
    q_s_m: np.ndarray  # (T, F) slot Q_S (convoy: arc distance)
    events: list = field(default_factory=list)  # list[Event]
    phase_kinds: dict = field(default_factory=dict)  # phase index -> kind
    zone_names: tuple[str, ...] = field(default=())
    aborted: str = ""  # why the mission stopped early ("" = it did not)

    @classmethod
    def empty(cls, names: tuple[str, ...], rows: int, zone_names: tuple[str, ...] = ()) -> Result:
        """A log of ``rows`` zeroed rows for the rovers ``names`` (index 0 = leader)."""
        n, nf, z = len(names), len(names) - 1, np.zeros
        return cls(
            names=tuple(names), t_s=z(rows), xy_m=z((rows, n, 2)), v_m_s=z((rows, n, 2)),
            heading_rad=z((rows, n)), f_desired_n=z((rows, n, 2)), f_applied_n=z((rows, n, 2)),
            saturated=z((rows, n), bool), signal=z((rows, n), bool), mu=z((rows, n)),
            beta_s_per_m=z((rows, n)), zone=z((rows, n), np.int32), e_m=z((rows, nf, 2)),
            e_dot_m_s=z((rows, nf, 2)), theta=z((rows, nf, 4, 2)),
            estimating=z((rows, nf), bool), in_formation=z((rows, nf), bool),
            lyapunov=z((rows, nf)), lyapunov_rate=z((rows, nf)), formation_error=z(rows),
            v_cmd_m_s=z(rows), omega_cmd_rad_s=z(rows), psi_cmd_rad=z(rows),
            v_mission_m_s=z(rows), omega_mission_rad_s=z(rows), speed_factor=z(rows),
            phase=z(rows, np.int32), q_n_m=z((rows, nf)), q_s_m=z((rows, nf)),
            zone_names=tuple(zone_names),
        )

    def speed_m_s(self) -> np.ndarray:
        """(T, N) speeds."""
        return np.hypot(self.v_m_s[..., 0], self.v_m_s[..., 1])

    def events_of(self, kind: str) -> list:
        """Events of one kind."""
        return [e for e in self.events if e.kind == kind]


@njit
def _leader_kernel(v_cmd: float, psi_cmd: float, v0: np.ndarray, psi0: float,
                   integral: np.ndarray, k_p: np.ndarray, k_i: np.ndarray,
                   f_max_per_kg: np.ndarray, dt: float, sense: np.ndarray,
                   f0d_out: np.ndarray, f0_out: np.ndarray, a0_out: np.ndarray,
                   yaw_rate: float) -> bool:
    """Leader PI (Eqs. 26-30) and the leader's sensing of its own motion.

    Writes f_0d and f_0 (after saturation) per unit mass and the measured
    acceleration a_0 (backward difference) into (1, 2) outputs, the integral in
    place, and ``sense`` = [omega_0, omega_0_dot, v0x_prev, v0y_prev]; returns
    whether the PI output is saturated.
    """
    fx, fy, ix, iy, sat = leader_pi_row(v_cmd, psi_cmd, v0[0, 0], v0[0, 1], integral[0, 0],
                                        integral[0, 1], k_p[0], k_i[0], f_max_per_kg[0], dt)
    integral[0, 0], integral[0, 1] = ix, iy
    f0d_out[0, 0], f0d_out[0, 1] = fx, fy
    # F_0 = sat{m f_0d, F_0^max} u_0   (Eq. 30)
    f0_out[0, 0], f0_out[0, 1], _ = saturate_row(fx, fy, f_max_per_kg[0])
    speed = max(math.hypot(v0[0, 0], v0[0, 1]), OMEGA_SPEED_GUARD_M_S)
    # omega_0 = f_0 . n_0 / v_0: lateral acceleration over speed (lateral force dropped)
    omega0 = (-f0_out[0, 0] * math.sin(psi0) + f0_out[0, 1] * math.cos(psi0)) / speed
    if not math.isnan(yaw_rate):
        # a rover whose heading is a body's (wheeled): its measured yaw rate (a gyro) is
        # d psi_0 / dt exactly; the formula above assumes the heading is the velocity's
        omega0 = yaw_rate
    sense[1] = (omega0 - sense[0]) / dt  # omega_0_dot: backward difference
    sense[0] = omega0
    a0_out[0, 0] = (v0[0, 0] - sense[2]) / dt
    a0_out[0, 1] = (v0[0, 1] - sense[3]) / dt
    sense[2], sense[3] = v0[0, 0], v0[0, 1]
    return sat


@njit
def _follower_kernel(r0: np.ndarray, v0: np.ndarray, f0: np.ndarray, psi0: np.ndarray,
                     q: np.ndarray, q_d: np.ndarray, q_dd: np.ndarray,
                     rn: np.ndarray, vn: np.ndarray, psin: np.ndarray, theta: np.ndarray,
                     k: np.ndarray, c: np.ndarray, p: np.ndarray, g: float,
                     mu_n: np.ndarray, mu_0: np.ndarray, beta_n: np.ndarray, beta_0: np.ndarray,
                     f_nd_out: np.ndarray, e_out: np.ndarray, e_dot_out: np.ndarray,
                     v_out: np.ndarray, v_dot_out: np.ndarray, rates_out: np.ndarray,
                     scratch: np.ndarray) -> float:
    """Followers' law (Eq. 38) from a received leader message and their own sensing.

    Writes f_nd (F, 2, per unit mass), e, e_dot, V, V_dot and the estimator rates
    (Eqs. 45-48, applied after the step once saturation is known); returns the
    formation error sum_n |e_n| (not yet divided by L, Eq. 36). ``scratch``: (>= F + 1, 2)
    work space (the heading vectors).
    """
    e, e_dot = e_out, e_dot_out
    tracking_errors_into(r0, v0, rn, vn, q, q_d, e, e_dot)
    s0, sn = scratch[:1], scratch[1:rn.shape[0] + 1]  # heading vectors (cos, sin psi)
    s0[0, 0], s0[0, 1] = math.cos(psi0[0]), math.sin(psi0[0])
    for f in range(sn.shape[0]):
        sn[f, 0], sn[f, 1] = math.cos(psin[f]), math.sin(psin[f])
    follower_adaptive_into(f0, s0, v0, sn, vn, e, e_dot, q_dd, theta, k, c, g, f_nd_out)
    estimator_rates_into(e, e_dot, p, s0, v0, sn, vn, rates_out)
    lyapunov_into(e, e_dot, theta, mu_n, mu_0, beta_n, beta_0, k, c, p, g, v_out, v_dot_out)
    total = 0.0
    for f in range(e.shape[0]):
        total += math.hypot(e[f, 0], e[f, 1])
    return total


@njit
def _convoy_kernel(s: np.ndarray, xy: np.ndarray, psi: np.ndarray, r0: np.ndarray,
                   v0: np.ndarray, a0: np.ndarray, psi0: float, q_s: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convoy separation q, q_dot, q_ddot (F, 2): the tailgate point at arc distance Q_n
    behind the leader on its travelled path (recorded in ``s``, ``xy``, ``psi``)."""
    n = s.shape[0] - 1
    head_arc = s[n] + math.hypot(r0[0, 0] - xy[n, 0], r0[0, 1] - xy[n, 1])
    pos, head, kappa = _path_at(s, xy, psi, head_arc - q_s, 0.05)
    speed = math.hypot(v0[0, 0], v0[0, 1])
    s0x, s0y = math.cos(psi0), math.sin(psi0)
    a_s = a0[0, 0] * s0x + a0[0, 1] * s0y  # the leader's acceleration along its heading
    nf = q_s.shape[0]
    q, q_d, q_dd = np.empty((nf, 2)), np.empty((nf, 2)), np.empty((nf, 2))
    for f in range(nf):
        tx, ty = math.cos(head[f]), math.sin(head[f])
        c = kappa[f] * speed * speed
        q[f, 0], q[f, 1] = pos[f, 0] - r0[0, 0], pos[f, 1] - r0[0, 1]
        # v_nd: along the path at the leader's path speed
        q_d[f, 0], q_d[f, 1] = speed * tx - v0[0, 0], speed * ty - v0[0, 1]
        # a_nd = v0_dot t + kappa v0^2 n (the path's curvature in the feed-forward)
        q_dd[f, 0] = a_s * tx + c * -ty - a0[0, 0]
        q_dd[f, 1] = a_s * ty + c * tx - a0[0, 1]
    return q, q_d, q_dd


class Simulation:
    """One fleet on one terrain, stepped with the paper's controllers and Sec. VI's coordination.

    The reference loop (sinks, viewers, monitors read its attributes). Many fleets in one
    world run the same behaviour as arrays (rover_mj.fleet_loop); tests/test_batch.py holds
    the two to bit identity.

    ``step()`` advances one control step; after it the attributes below hold that
    step's values (the monitors are computed every step, logged or not):
    ``e``, ``e_dot`` (F, 2), ``V``, ``V_dot`` (F,), ``e_formation`` (float),
    ``f_desired`` (N, 2), ``saturated`` (N,), ``estimating`` (F,), ``theta`` (F, 4, 2),
    ``signal_on`` (N,), ``flags_in_formation`` (F,), ``lam`` (speed factor).
    """

    def __init__(self, scenario: Scenario, terrain: TerrainMap | None = None) -> None:
        self.sc = sc = scenario
        self.terrain = terrain if terrain is not None else terrain_of(sc)
        self.plant = Plant.from_scenario(sc, self.terrain)
        n = self.plant.n
        self.n, self.nf = n, nf = n, n - 1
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
        self.freeze = sc.coordination.freeze_estimates
        self.theta = np.zeros((nf, 4, 2))
        self.theta[:, 0:2, :] = np.array([r.mu_hat0 for r in fol])[:, None, None]
        self.theta[:, 2:4, :] = np.array([r.beta_hat0_s_per_m for r in fol])[:, None, None]
        self.mission = Mission(sc)
        self.shaper = CommandShaper(sc.shaping.accel_m_s2, sc.shaping.turn_ramp_s,
                                    np.deg2rad(lead.start_heading_deg))
        self.segment = None
        self.formation = None
        self.ladder: Ladder | None = None
        self.path = LeaderPath()
        zeros = np.zeros(nf)
        self.q_n, self.q_s = zeros.copy(), zeros.copy()
        self.dq_n, self.dq_s, self.ddq_n, self.ddq_s = (zeros.copy() for _ in range(4))
        self.size_m = 1.0
        self._set_formation(sc.formation)
        # channels (Fig. 1): one broadcast link down, one link up per follower
        co, cm = sc.coordination, sc.comms
        down, up = cm.leader_to_followers, cm.followers_to_leader
        self.to_followers: Channel[LeaderState] = Channel(down.delay_s, down.drop_probability,
                                                          seed=_seed(sc.seed, 0))
        self.to_leader = LinkBank(up.delay_s, up.drop_probability, seed=_seed(sc.seed, 1))
        self.resend_s, self.expiry_s = cm.resend_s, cm.expiry_s
        self._last_sent_each = np.full(nf, -np.inf)
        self._last_sent = -np.inf  # the oldest of the followers' last sends
        self._sent_state = np.zeros((nf, 2), dtype=bool)  # (saturated, in_formation) last sent
        # saturation signals (index 0 = the leader's own, kept locally)
        self.tau = np.array([r.saturation_delay_s for r in rovers])
        self.hold_s = co.hold_s
        self._sat_time = np.zeros(n)
        self._free_time = np.zeros(n)
        self.signal_on = np.zeros(n, dtype=bool)
        self._report_speed = np.zeros(n)
        self._speed_prev = np.zeros(n)
        self._signal_prev = np.zeros(n, dtype=bool)
        # in-formation flags (followers)
        self.tol = (co.in_formation_tol_m, co.in_formation_tol_m_s, co.in_formation_hold_s)
        self._inform_time = np.zeros(nf)
        self.flags_in_formation = np.zeros(nf, dtype=bool)
        self._inform_prev = np.zeros(nf, dtype=bool)
        # the leader's view of the followers' flags
        self._lv_sat = np.zeros(n, dtype=bool)
        self._lv_speed = np.zeros(n)
        self._lv_inform = np.zeros(nf, dtype=bool)
        self._lv_time = np.full(nf, -np.inf)
        self.adapt = co.speed_adaptation
        self.regulator = SpeedRegulator(n, restore_per_s=co.restore_per_s)
        self._slot_speed = np.zeros(n)
        self._slot_key = None
        self.lam = 1.0  # commanded speed factor (follows the regulator's lambda)
        self.impassable = False
        self.stall_s = co.stall_s
        self._best_err = np.full(nf, np.inf)
        self._best_time = np.zeros(nf)
        self._stall_reported = np.zeros(nf, dtype=bool)
        self.events: list[Event] = []
        self._touching = np.zeros(n, dtype=bool)
        o = self.plant.observe()  # persistent buffers: slice them once
        self._v_lead, self._xy_lead, self._psi_lead = o.v_m_s[:1], o.xy_m[:1], o.heading_rad[:1]
        self._xy_f, self._v_f, self._psi_f = o.xy_m[1:], o.v_m_s[1:], o.heading_rad[1:]
        self._mu_f, self._mu_l = o.mu[1:], o.mu[:1]
        self._beta_f, self._beta_l = o.beta_s_per_m[1:], o.beta_s_per_m[:1]
        self._sense = np.zeros(4)  # leader: omega_0, omega_0_dot, previous v_0 (x, y)
        self._a0 = np.zeros((1, 2))
        self._mass_f = self.mass[1:, None]
        self.f_desired = np.zeros((n, 2))
        self.e = np.zeros((nf, 2))
        self.e_dot = np.zeros((nf, 2))
        self.V = np.zeros(nf)
        self.V_dot = np.zeros(nf)
        self.e_formation = 0.0
        self.saturated = np.zeros(n, dtype=bool)
        self.estimating = np.zeros(nf, dtype=bool)
        self._f0d = np.zeros((1, 2))
        self._f0 = np.zeros((1, 2))
        self._f_nd = np.zeros((nf, 2))
        self._rates = np.zeros((nf, 4, 2))
        self._scratch = np.zeros((nf + 1, 2))
        self._frozen = np.zeros(nf, dtype=bool)
        self.commands = (0.0, 0.0, 0.0)  # (v_0d, omega_0d, psi_0d) the PI gets
        self.targets = (0.0, 0.0)  # mission (v_0d, omega_0d) before shaping and adaptation
        self.finished = False
        self.interrupted = False

    # -- formations ---------------------------------------------------------------------
    def _set_formation(self, formation, t_s: float = 0.0, ladder_s: float = 0.0) -> None:
        q_n, q_s = slots(formation, self.nf)
        if ladder_s > 0 and self.nf:
            self.ladder = Ladder(self.q_n.copy(), self.q_s.copy(), q_n, q_s, t_s, ladder_s)
        else:
            self.ladder = None
            self.q_n, self.q_s = q_n, q_s
            self.dq_n, self.dq_s, self.ddq_n, self.ddq_s = (np.zeros(self.nf) for _ in range(4))
        self.formation = formation
        self.convoy = formation.shape == "convoy"
        self.size_m = formation_size_m(q_n, q_s)

    def _event(self, t: float, kind: str, rover: str, value: float, text: str) -> None:
        self.events.append(Event(t, kind, rover, float(value), text))

    # -- one step -------------------------------------------------------------------------
    def step(self) -> None:
        """One control step: observe, coordinate, command, control, actuate, integrate, monitor."""
        self.control()
        self.after_physics(self.plant.step(self.f_desired))

    def control(self) -> None:
        """The part of a step before the physics: observe, coordinate, command, control
        (writes ``f_desired``)."""
        plant, dt, nf = self.plant, self.dt, self.nf
        obs = plant.observe()
        t = obs.t_s
        names = plant.names
        # leader: the followers' flags as received (an old flag expires)
        for rep in self.to_leader.receive(t):
            i = rep.follower
            self._lv_time[i] = rep.t_s
            self._lv_sat[i + 1], self._lv_speed[i + 1] = rep.saturated, rep.speed_m_s
            self._lv_inform[i] = rep.in_formation
        if nf and t - self._lv_time.min() > self.expiry_s:
            stale = t - self._lv_time > self.expiry_s
            self._lv_sat[1:][stale] = False
            self._lv_inform[stale] = False
        # leader's own signal is local (Sec. VI.B)
        self._lv_sat[0], self._lv_speed[0] = self.signal_on[0], self._report_speed[0]
        # mission timeline
        seg = self.mission.advance(t, bool(self._lv_inform.all()), self.shaper.psi_cmd,
                                   self.shaper.w_cmd, self.shaper.ramp)
        if self.mission.events:
            for te, kind, text in self.mission.drain_events():
                self._event(te, kind, "", -1 if seg is None else seg.index, text)
        if seg is not self.segment:
            self.segment = seg
            if seg is not None and seg.formation is not self.formation:
                self._set_formation(seg.formation, t, seg.ladder_s)
                self.regulator.reset()
            if seg is None:
                self.finished = True
        if self.ladder is not None:
            (self.q_n, self.q_s, self.dq_n, self.dq_s, self.ddq_n,
             self.ddq_s) = self.ladder.slots(t)
            if self.ladder.done(t):
                self.ladder = None
                self.dq_n, self.dq_s, self.ddq_n, self.ddq_s = (np.zeros(self.nf) for _ in range(4))
        v_t, w_t = (seg.speed_m_s, seg.turn_rate_rad_s) if seg is not None else (0.0, 0.0)
        self.targets = (v_t, w_t)
        # speed regulator (Eqs. 68-71): lambda from the most limiting report
        enabled = self.adapt and seg is not None and seg.adapt and self.ladder is None
        slot_speed = self._slot_speed
        key = self._slot_key
        if key is None or v_t != key[0] or w_t != key[1] or self.q_n is not key[2]:
            self._slot_key = (v_t, w_t, self.q_n)  # slot mission speeds, when they change
            slot_speed[0] = v_t
            slot_speed[1:] = slot_mission_speed(v_t, w_t, self.q_n, self.q_s)
        lam_reg = self.regulator.update(self._lv_sat, self._lv_speed, slot_speed, dt, enabled)
        if enabled and self.regulator.impassable and not self.impassable:
            self.impassable = True
            i = self.regulator.limiting()
            self.events.append(rover_event(t, "impassable", names[i], self._lv_speed[i]))
        if self.impassable:
            lam_reg = 0.0
        if lam_reg < self.lam:
            self.lam = max(lam_reg, self.lam - LAMBDA_DROP_PER_S * dt)
        else:
            self.lam = lam_reg
        v_cmd, _, psi_cmd = self.commands = self.shaper.step(t, dt, v_t, w_t, self.lam)
        # leader: PI on velocity (Eqs. 26-29), saturation (Eq. 30), own turn rate
        sense = self._sense
        _leader_kernel(v_cmd, psi_cmd, self._v_lead, float(obs.heading_rad[0]), self.integral,
                       self.k_p, self.k_i, self.fmax_per_kg0, dt, sense, self._f0d, self._f0,
                       self._a0, float(plant.yaw_rate_rad_s[0]))
        # the slot arrays are replaced, never mutated, so the message may share them
        self.to_followers.send(LeaderState(
            t, self._xy_lead.copy(), self._v_lead.copy(), self._f0.copy(), self._psi_lead.copy(),
            sense[0:1].copy(), sense[1:2].copy(), self._a0.copy(), self.q_n, self.q_s, self.dq_n,
            self.dq_s, self.ddq_n, self.ddq_s, self.convoy), t)
        np.multiply(self._f0d, self.mass[:1, None], out=self.f_desired[:1])
        msg = self.to_followers.receive(t) if nf else None  # followers see only the message
        if msg is None and nf:
            self.f_desired[1:] = 0.0  # nothing received yet (delay, loss): followers wait
        if msg is not None:
            q, q_d, q_dd = self._separation(msg)
            total = _follower_kernel(
                msg.r0_m, msg.v0_m_s, msg.f0_n_kg, msg.psi0_rad, q, q_d, q_dd, self._xy_f,
                self._v_f, self._psi_f, self.theta, self.k, self.c, self.p, self.g, self._mu_f,
                self._mu_l, self._beta_f, self._beta_l, self._f_nd, self.e, self.e_dot, self.V,
                self.V_dot, self._rates, self._scratch)
            self.e_formation = total / self.size_m  # Eq. 36
            np.multiply(self._f_nd, self._mass_f, out=self.f_desired[1:])
        self._t, self._obs, self._msg, self._v_cmd = t, obs, msg, v_cmd

    def after_physics(self, sat: np.ndarray) -> None:
        """The part of a step after the physics (``sat``: (N,) saturation flags of this
        fleet): collisions, signals and reports, estimators."""
        plant, dt = self.plant, self.dt
        t, obs, msg, v_cmd = self._t, self._obs, self._msg, self._v_cmd
        self.saturated = sat
        if plant.n_contacts or self._touching.any():  # a rover against an obstacle
            now = plant.contacts()
            for i in np.flatnonzero(now & ~self._touching):
                self.events.append(rover_event(t, "collision", plant.names[i], obs.speed_m_s[i]))
            self._touching = now
        self._signals(t, obs, sat, v_cmd)
        if msg is not None:
            frozen = self._frozen
            if self.freeze:
                np.logical_or(sat[1:], self.no_estimate, out=frozen)  # halted (Sec. VI.A)
            else:
                frozen[:] = self.no_estimate
            np.logical_not(frozen, out=self.estimating)
            estimators_inplace(self.theta, self._rates, frozen, dt)

    def _separation(self, msg: LeaderState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, q_dot, q_ddot (F, 2) from the leader's message (rigid, ladder or convoy)."""
        if not msg.convoy:
            return slot_q(msg.q_n_m, msg.q_s_m, msg.dq_n_m_s, msg.dq_s_m_s, msg.ddq_n_m_s2,
                          msg.ddq_s_m_s2, msg.psi0_rad, msg.omega0_rad_s, msg.omega0_dot_rad_s2)
        r0 = msg.r0_m[0]
        path = self.path
        path.add(r0, float(msg.psi0_rad[0]))
        n = path.n
        return _convoy_kernel(path.s[:n], path.xy[:n], path.psi[:n], msg.r0_m, msg.v0_m_s,
                              msg.a0_m_s2, float(msg.psi0_rad[0]), msg.q_s_m)

    def _signals(self, t: float, obs, sat: np.ndarray, v_cmd: float) -> None:
        """Saturation signals, in-formation flags, and the followers' reports to the leader."""
        nf, names = self.nf, self.plant.names
        tol_m, tol_v, hold = self.tol
        changed = flags_kernel(sat, self.plant.f_applied_n, obs.heading_rad, obs.speed_m_s,
                               self._speed_prev, self.e, self.e_dot, v_cmd, self.tau, self.hold_s, self.dt,
                               self._sat_time, self._free_time, self.signal_on,
                               self._report_speed, tol_m, tol_v, hold, self._inform_time,
                               self.flags_in_formation)
        if changed:
            for i in np.flatnonzero(self.signal_on != self._signal_prev):
                kind = "saturation_reported" if self.signal_on[i] else "saturation_cleared"
                self.events.append(rover_event(t, kind, names[i], obs.speed_m_s[i]))
            for i in np.flatnonzero(self.flags_in_formation & ~self._inform_prev):
                self.events.append(rover_event(t, "in_formation", names[i + 1],
                                               np.hypot(*self.e[i])))
            self._signal_prev[:] = self.signal_on
            self._inform_prev[:] = self.flags_in_formation
        if not nf:
            return
        if self.segment is not None and self.segment.kind == "rendezvous":
            self._stall(t)
        if changed or t - self._last_sent >= self.resend_s - 1e-12:
            # a flag changed (event-triggered) or the periodic resend is due
            if changed:
                sent = self._sent_state
                due = ((self.signal_on[1:] != sent[:, 0]) | (self.flags_in_formation != sent[:, 1])
                       | (t - self._last_sent_each >= self.resend_s - 1e-12))
            else:
                due = t - self._last_sent_each >= self.resend_s - 1e-12
            idx = np.flatnonzero(due)
            if idx.size:
                self.to_leader.send(FollowerReports(
                    t, idx, self.signal_on[1:][idx].copy(), self._report_speed[1:][idx].copy(),
                    self.flags_in_formation[idx].copy()), t)
                self._last_sent_each[idx] = t
                self._sent_state[idx, 0] = self.signal_on[1:][idx]
                self._sent_state[idx, 1] = self.flags_in_formation[idx]
                self._last_sent = float(self._last_sent_each.min())

    def _stall(self, t: float) -> None:
        """Rendezvous: report followers whose error has not shrunk for ``stall_s``."""
        err = np.hypot(self.e[:, 0], self.e[:, 1])
        better = err < 0.99 * self._best_err
        self._best_err = np.where(better, err, self._best_err)
        self._best_time = np.where(better, t, self._best_time)
        stuck = (~self.flags_in_formation) & (t - self._best_time >= self.stall_s) & ~self._stall_reported
        for i in np.flatnonzero(stuck):
            self.events.append(rover_event(t, "rendezvous_stalled", self.plant.names[i + 1],
                                           err[i], self.stall_s))
            self._stall_reported[i] = True

    # -- a whole run ----------------------------------------------------------------------
    def run(self, duration_s: float | None = None, log_every: int = 1, sinks: tuple = (),
            block_s: float = 1.0, monitors: tuple = (), should_stop=None) -> Result:
        """Run for ``duration_s``; by default until the mission ends (or the scenario's
        ``duration_s`` when it sets one). A mission aborted (rendezvous timeout) ends the run.

        Row i holds the state observed at t_i, the commands and forces computed from
        it, and the estimates used in that step. Every ``block_s`` of simulated time the
        new rows are handed to each sink (``write_block(log, start, stop)``); at the end,
        also after Ctrl-C or an error, the sinks get the last rows and are closed
        (``close(events)``), so their files are complete. ``monitors`` are
        ``(callable(sim), every_steps)`` pairs called during the run (viewer, renderer).
        ``should_stop()`` is polled every 100 steps: when it returns True the run ends at
        that safe point (signals set it; a sink is never interrupted mid-write) and
        ``Result.aborted`` says "interrupted".
        """
        steps = self.begin(duration_s, log_every, sinks, block_s)
        try:
            for k in range(steps):
                self.log_before(k)
                self.step()
                if self.log_after(k, monitors, should_stop):
                    break
        finally:
            log = self.end()
        return log

    # -- the run's pieces ------------------------------------------------------------------
    def begin(self, duration_s: float | None = None, log_every: int = 1, sinks: tuple = (),
              block_s: float = 1.0) -> int:
        """Allocate the log of a run; returns its number of steps (see :meth:`run`)."""
        sc, plant = self.sc, self.plant
        total = sc.total_duration_s() if duration_s is None else duration_s
        self._until_end = duration_s is None and sc.duration_s <= 0
        steps = int(round(total / self.dt))
        rows = (steps - 1) // log_every + 1 if steps else 0
        log = Result.empty(plant.names, rows, self.terrain.zone_names())
        log.phase_kinds = {i: ph.kind for i, ph in enumerate(sc.phases)} | {-1: "done"}
        log.events = self.events  # the live list: sinks see events as they happen
        self._log, self._row, self._flushed, self._rows = log, 0, 0, rows
        self._log_every, self._sinks = log_every, sinks
        self._block_rows = max(1, int(round(block_s / (self.dt * log_every))))
        return steps

    def log_before(self, k: int) -> None:
        """Step ``k`` is about to run: log the observation it acts on (logged steps)."""
        if k % self._log_every:
            return
        log, row, obs = self._log, self._row, self.plant.observe()
        log.t_s[row] = obs.t_s
        log.xy_m[row] = obs.xy_m
        log.v_m_s[row] = obs.v_m_s
        log.heading_rad[row] = obs.heading_rad
        log.mu[row] = obs.mu
        log.beta_s_per_m[row] = obs.beta_s_per_m
        log.zone[row] = obs.zone
        self._theta_used = self.theta.copy()

    def log_after(self, k: int, monitors: tuple = (), should_stop=None) -> bool:
        """Step ``k`` ran: log what it computed, feed sinks and monitors; True = the run ends."""
        if k % self._log_every == 0:
            log, row = self._log, self._row
            log.f_desired_n[row] = self.f_desired
            log.f_applied_n[row] = self.plant.f_applied_n
            log.saturated[row] = self.saturated
            log.signal[row] = self.signal_on
            log.v_cmd_m_s[row], log.omega_cmd_rad_s[row], log.psi_cmd_rad[row] = self.commands
            log.v_mission_m_s[row], log.omega_mission_rad_s[row] = self.targets
            log.speed_factor[row] = self.lam
            log.phase[row] = self.segment.index if self.segment is not None else -1
            if self.nf:
                log.e_m[row], log.e_dot_m_s[row] = self.e, self.e_dot
                log.theta[row] = self._theta_used
                log.estimating[row] = self.estimating
                log.in_formation[row] = self.flags_in_formation
                log.formation_error[row] = self.e_formation
                log.lyapunov[row], log.lyapunov_rate[row] = self.V, self.V_dot
                log.q_n_m[row], log.q_s_m[row] = self.q_n, self.q_s
            row += 1
            self._row = row
            if self._sinks and row - self._flushed >= self._block_rows:
                for sink in self._sinks:
                    sink.write_block(log, self._flushed, row)
                self._flushed = row
        for fn, every in monitors:
            if k % every == 0:
                fn(self)
        if self.mission.aborted or (self._until_end and self.finished):
            return True
        if should_stop is not None and k % 100 == 0 and should_stop():
            self.interrupted = True
            return True
        return False

    def end(self) -> Result:
        """Close the sinks (last rows, events) and return the log trimmed to the rows run."""
        log, row, flushed, rows = self._log, self._row, self._flushed, self._rows
        for sink in self._sinks:
            sink.write_block(log, flushed, row)
            sink.close(self.events)
        for name in vars(log):
            value = getattr(log, name)
            if isinstance(value, np.ndarray) and value.shape[:1] == (rows,) and row < rows:
                setattr(log, name, value[:row])
        log.events = list(self.events)
        log.aborted = "interrupted" if self.interrupted else self.mission.aborted
        return log


def _seed(seed: int, stream: int) -> int:
    """A deterministic, independent seed per random stream of a run."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])
