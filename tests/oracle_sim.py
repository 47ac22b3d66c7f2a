"""TEST ORACLE (not part of the library): the pre-one-loop Python loop of one fleet.

Kept under tests/ only as an independent Python statement of the loop's rules, per step,
with Python channel objects, Mission/CommandShaper/SpeedRegulator objects and plant.step;
tests/test_batch.py holds the compiled mission loop (rover_mj.fleet_loop) to it bit for
bit. The original module docstring follows.

The closed loop: plant, leader, followers, coordination and monitors.

This module wires the pieces; the laws live in :mod:`rover_mj.laws`, the
coordination rules in :mod:`rover_mj.coordination`, the MuJoCo side in
:mod:`rover_mj.plant`. Rovers talk only through channels
(:mod:`rover_mj.channels`): the leader's state reaches the followers as
:class:`LeaderState` messages, and the followers' saturation and in-formation
flags reach the leader as :class:`FollowerReport` messages.
"""

from __future__ import annotations

import numpy as np
from oracle_parts import (
    Broadcast,
    CommandShaper,
    FollowerReports,
    LeaderPath,
    LeaderState,
    LinkBank,
    SpeedRegulator,
)

from rover_mj.channels import stream_seed as _seed
from rover_mj.coordination import flags_kernel, slot_mission_speed
from rover_mj.fleet_laws import LAMBDA_DROP_PER_S, REST_SPEED_M_S
from rover_mj.fleet_laws import convoy_kernel as _convoy_kernel
from rover_mj.fleet_laws import follower_kernel as _follower_kernel
from rover_mj.fleet_laws import leader_kernel as _leader_kernel
from rover_mj.fleet_laws import travel_heading as _travel_heading
from rover_mj.fleet_laws import true_error_sum as _true_error_sum
from rover_mj.formations import Ladder, formation_size_m, slot_q, slots
from rover_mj.laws.follower import estimators_inplace
from rover_mj.laws.planar import norm2, norm2_array
from rover_mj.mission import Mission
from rover_mj.plant import Plant
from rover_mj.record import Event, Result, rover_event
from rover_mj.scenario import Scenario, follower_links
from rover_mj.sim import terrain_of
from rover_mj.terrain import TerrainMap


class OracleSimulation:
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
        self.resume_s = sc.coordination.estimate_resume_s
        self._unsat_time = np.full(nf, np.inf)  # unsaturated for (s)
        self.theta = np.zeros((nf, 4, 2))
        self.theta[:, 0:2, :] = np.array([r.mu_hat0 for r in fol])[:, None, None]
        self.theta[:, 2:4, :] = np.array([r.beta_hat0_s_per_m for r in fol])[:, None, None]
        self.mission = Mission(sc)
        self.shaper = CommandShaper(sc.shaping.accel_m_s2, sc.shaping.turn_ramp_s,
                                    np.deg2rad(lead.start_heading_deg))
        self.segment = None
        self.formation = None
        self.ladder: Ladder | None = None
        self.paths = [LeaderPath() for _ in range(nf)]  # each follower's record (convoy)
        zeros = np.zeros(nf)
        self.q_n, self.q_s = zeros.copy(), zeros.copy()
        self.dq_n, self.dq_s, self.ddq_n, self.ddq_s = (zeros.copy() for _ in range(4))
        self.size_m = 1.0
        self._set_formation(sc.formation)
        # channels (Fig. 1): one broadcast down, each follower with its own delay and loss,
        # and one link up per follower
        co, cm = sc.coordination, sc.comms
        links = follower_links(cm, sc.rovers)
        self.to_followers: Broadcast[LeaderState] = Broadcast(
            [d.delay_s for d, _ in links], [d.drop_probability for d, _ in links],
            seed=_seed(sc.seed, 0))
        self.to_leader = LinkBank([u.delay_s for _, u in links],
                                  [u.drop_probability for _, u in links], seed=_seed(sc.seed, 1))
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
        self._sense = np.zeros(5)  # leader: omega_0, omega_0_dot, previous v_0 (x, y), at rest
        self._a0 = np.zeros((1, 2))
        self._mass_f = self.mass[1:, None]
        self.f_desired = np.zeros((n, 2))
        self.e = np.zeros((nf, 2))
        self.e_dot = np.zeros((nf, 2))
        self.V = np.zeros(nf)
        self.V_dot = np.zeros(nf)
        self.e_formation = 0.0
        self.e_perceived = 0.0
        self._work_true = np.zeros((2, nf, 2))
        self._e_norm = np.zeros(nf)  # |e_n| (the law's output)
        self.saturated = np.zeros(n, dtype=bool)
        self.estimating = np.zeros(nf, dtype=bool)
        self._f0d = np.zeros((1, 2))
        self._f0 = np.zeros((1, 2))
        self._f_nd = np.zeros((nf, 2))
        self._rates = np.zeros((nf, 4, 2))
        self._scratch = np.zeros((nf + 2, 2))
        self._at_rest = np.zeros(nf, dtype=bool)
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
        _leader_kernel(v_cmd, self.commands[1], psi_cmd, self._v_lead, float(obs.heading_rad[0]),
                       self.integral, self.k_p, self.k_i, self.fmax_per_kg0, dt, sense, self._f0d, self._f0,
                       self._a0, float(plant.yaw_rate_rad_s[0]))
        # the slot arrays are replaced, never mutated, so the message may share them
        self.to_followers.send(LeaderState(
            t, self._xy_lead.copy(), self._v_lead.copy(), self._f0.copy(), self._psi_lead.copy(),
            sense[0:1].copy(), sense[1:2].copy(), self._a0.copy(), bool(sense[4]), self.q_n,
            self.q_s, self.dq_n, self.dq_s, self.ddq_n, self.ddq_s, self.convoy), t)
        np.multiply(self._f0d, self.mass[:1, None], out=self.f_desired[:1])
        msgs = [self.to_followers.receive(f, t) for f in range(nf)]  # each sees only its own
        total = 0.0
        true_err = np.full(nf, -1.0)  # |e_n| where the law's equals the true one
        for f, msg in enumerate(msgs):
            one = slice(f, f + 1)
            if msg is None:
                self.f_desired[1 + f] = 0.0  # nothing received yet (delay, loss): it waits
                continue
            q, q_d, q_dd = self._separation(msg, f)
            e_f = _follower_kernel(
                msg.r0_m, msg.v0_m_s, msg.f0_n_kg, msg.psi0_rad, msg.at_rest, msg.a0_m_s2, q, q_d,
                q_dd, self._xy_f[one], self._v_f[one], self._psi_f[one], self.theta[one],
                self.k[one], self.c[one], self.p[one], self.g, self._mu_f[one], self._mu_l,
                self._beta_f[one], self._beta_l, self._f_nd[one], self.e[one], self.e_dot[one],
                self.V[one], self.V_dot[one], self._rates[one], self._e_norm[one], self._scratch)
            total += e_f
            if msg.t_s == t and msg.convoy == self.convoy:  # this step's true state
                true_err[f] = e_f
            self._at_rest[f] = norm2(self._v_f[f, 0], self._v_f[f, 1]) <= REST_SPEED_M_S
            np.multiply(self._f_nd[one], self._mass_f[one], out=self.f_desired[1 + f:2 + f])
        if any(m is not None for m in msgs):
            self.e_perceived = total / self.size_m  # Eq. 36 on the received states
        if nf:  # Eq. 36 on true positions, every follower (rover_mj.fleet_loop._post)
            total_true = 0.0
            for f, msg in enumerate(msgs):
                if true_err[f] >= 0.0:
                    total_true += true_err[f]
                    continue
                one = slice(f, f + 1)
                on_path = self.convoy and msg is not None and msg.convoy
                path = self.paths[f]
                n = path.n if on_path else 0
                total_true += _true_error_sum(
                    self._xy_lead[0], float(self._psi_lead[0]), self._xy_f[one], self.q_n[one],
                    self.q_s[one], on_path, path.s[:n], path.xy[:n], path.psi[:n],
                    self._work_true[0, :1], self._work_true[1, :1])
            self.e_formation = total_true / self.size_m
        msg = msgs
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
        if self.nf:
            heard = np.array([m is not None for m in msg])
            frozen = self._frozen
            self._unsat_time = np.where(heard, np.where(sat[1:], 0.0, self._unsat_time + dt),
                                        self._unsat_time)
            if self.freeze:  # halted (Sec. VI.A) until resume_s unsaturated
                held = sat[1:] | (self._unsat_time < self.resume_s - 1e-12)
                np.logical_or(held, self.no_estimate, out=frozen)
            else:
                frozen[:] = self.no_estimate
            frozen |= self._at_rest  # and at rest
            self.estimating[heard] = ~frozen[heard]
            frozen |= ~heard  # nothing received yet: no law ran
            estimators_inplace(self.theta, self._rates, frozen, dt)

    def _separation(self, msg: LeaderState, f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Follower f's q, q_dot, q_ddot (1, 2) from its message (rigid, ladder or convoy)."""
        one = slice(f, f + 1)
        if not msg.convoy:
            return slot_q(msg.q_n_m[one], msg.q_s_m[one], msg.dq_n_m_s[one], msg.dq_s_m_s[one],
                          msg.ddq_n_m_s2[one], msg.ddq_s_m_s2[one], msg.psi0_rad,
                          msg.omega0_rad_s, msg.omega0_dot_rad_s2)
        r0 = msg.r0_m[0]
        path = self.paths[f]
        v0 = msg.v0_m_s[0]
        psi_path = _travel_heading(float(v0[0]), float(v0[1]), float(msg.psi0_rad[0]))
        path.add(r0, psi_path)
        n = path.n
        return _convoy_kernel(path.s[:n], path.xy[:n], path.psi[:n], msg.r0_m, msg.v0_m_s,
                              msg.a0_m_s2, psi_path, msg.q_s_m[one])

    def _signals(self, t: float, obs, sat: np.ndarray, v_cmd: float) -> None:
        """Saturation signals, in-formation flags, and the followers' reports to the leader."""
        nf, names = self.nf, self.plant.names
        tol_m, tol_v, hold = self.tol
        changed = flags_kernel(sat, self.plant.f_applied_n, obs.heading_rad, obs.speed_m_s,
                               self._speed_prev, self.e, self.e_dot, v_cmd, self.tau, self.hold_s, self.dt,
                               self._sat_time, self._free_time, self.signal_on,
                               self._report_speed, tol_m, tol_v, hold, self._inform_time,
                               self.flags_in_formation)
        if nf:  # a follower that has heard nothing has no error to be small
            unheard = np.array([m is None for m in self._msg])
            self.flags_in_formation[unheard] = False
            self._inform_time[unheard] = 0.0
        if changed:
            for i in np.flatnonzero(self.signal_on != self._signal_prev):
                kind = "saturation_reported" if self.signal_on[i] else "saturation_cleared"
                self.events.append(rover_event(t, kind, names[i], obs.speed_m_s[i]))
            for i in np.flatnonzero(self.flags_in_formation & ~self._inform_prev):
                self.events.append(rover_event(t, "in_formation", names[i + 1],
                                               norm2(*self.e[i])))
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
        err = norm2_array(self.e[:, 0], self.e[:, 1])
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
        log.xy_sensed_m[row] = obs.xy_m  # (the oracle has no sensing models)
        log.v_sensed_m_s[row] = obs.v_m_s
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
            log.omega_0_rad_s[row] = self._sense[0]
            log.phase[row] = self.segment.index if self.segment is not None else -1
            if self.nf:
                log.e_m[row], log.e_dot_m_s[row] = self.e, self.e_dot
                log.theta[row] = self._theta_used
                log.estimating[row] = self.estimating
                log.in_formation[row] = self.flags_in_formation
                log.formation_error[row] = self.e_formation
                log.formation_error_perceived[row] = self.e_perceived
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
