"""The controllers of K fleets as arrays over every rover of every fleet (rover_mj.batch).

:class:`rover_mj.sim.Simulation` runs one fleet with Python objects per step (channels
carrying message objects, the mission, the shaper, the regulator). Here the same laws
and the same coordination run for all fleets of a batch at once: the state of every
fleet lives in flat arrays (per fleet (K, ...), per rover (N, ...), per follower (F, ...),
with each fleet's index ranges), and each control step is three compiled calls over all
fleets (:func:`_pre`, :func:`_post` before the physics, :func:`_after` after it). They
call the very same compiled laws as ``Simulation`` on each fleet's rows (leader PI,
follower law, estimators, regulator, flags, slot geometry, convoy path), so every fleet's
arithmetic is the same, in the same order, as alone: tests/test_batch.py checks bit
identity.

Python runs only where something happens, and only for those fleets:

* a phase may change (a compiled "due" test mirrors :meth:`Mission.advance`'s conditions:
  start, end time, heading reached, rendezvous flags or timeout): ``Mission.advance``;
* an event (a signal or flag changed, a contact began, a follower stalled, impassable
  terrain): the event text;
* a lossy channel's random draws run low: refilled in blocks from that fleet's own
  Generator (the same numbers, in the same order, as one draw per message);
* a convoy path's buffer is full: doubled.

Channels keep their semantics: the down-link (leader state, every step) and the up-links
(follower reports, on change and every ``resend_s``) are FIFO ring buffers with the
fleet's delay and loss; a zero-delay lossless link delivers in the same step (down) or
the next (up), as :class:`rover_mj.channels.Channel` does. No object is exchanged: a
message is a row of floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .coordination import flags_kernel, regulator_kernel
from .formations import Ladder, ladder_slots, path_add, slot_q, slots
from .laws._jit import njit
from .mission import Mission
from .scenario import Scenario
from .sim import (
    LAMBDA_DROP_PER_S,
    Event,
    Result,
    _convoy_kernel,
    _estimate_kernel,
    _follower_kernel,
    _leader_kernel,
    _seed,
)
from .terrain import TerrainMap

#: mission states of the compiled due test (see Mission.due_state)
M_NEW, M_MOVING, M_RENDEZVOUS, M_DONE = 0, 1, 2, 3
#: columns of a leader message row: r0 (2), v0 (2), f0 (2), psi0, omega0, omega0_dot, a0 (2)
MSG_COLS = 11
#: columns of a follower's slot row in a message: Q_N, Q_S, their rates and accelerations
SLOT_COLS = 6
#: columns of a follower report in an up-link FIFO: arrival, t_s, saturated, speed, in_formation
REP_COLS = 5
#: random draws kept per fleet and channel (refilled in blocks)
RAND_BLOCK = 4096
#: the regulator's skip threshold and impassable ratio (SpeedRegulator's defaults)
MIN_SLOT_SPEED_M_S = 0.05
IMPASSABLE_LAMBDA = 0.02


class FleetArrays(NamedTuple):
    """Per-fleet state, each (K, ...). Index ranges: rovers rs:re, followers fs:fe."""

    rs: np.ndarray  # (K,) int first rover (the leader)
    re: np.ndarray  # (K,) int one past the last rover
    fs: np.ndarray  # (K,) int first follower
    fe: np.ndarray  # (K,) int one past the last follower
    active: np.ndarray  # (K,) bool: the fleet is still running
    # leader PI (Eqs. 26-30) and its sensing
    k_p: np.ndarray  # (K,) 1/s
    k_i: np.ndarray  # (K,) 1/s^2
    fmax_per_kg: np.ndarray  # (K,) leader F_max / m (N/kg)
    integral: np.ndarray  # (K, 2) PI integral (m)
    sense: np.ndarray  # (K, 4) omega_0, omega_0_dot, previous v_0 (x, y)
    a0: np.ndarray  # (K, 2) measured leader acceleration (m/s^2)
    f0d: np.ndarray  # (K, 2) leader's desired force per kg before saturation
    f0: np.ndarray  # (K, 2) after saturation
    # command shaper (mission.CommandShaper)
    accel: np.ndarray  # (K,) m/s^2
    ramp: np.ndarray  # (K,) turn ramp (s)
    v_shaped: np.ndarray  # (K,)
    w_shaped: np.ndarray  # (K,)
    v_cmd: np.ndarray  # (K,) v_0d the PI gets (m/s)
    w_cmd: np.ndarray  # (K,) omega_0d (rad/s)
    psi_cmd: np.ndarray  # (K,) psi_0d (rad)
    w_from: np.ndarray  # (K,)
    w_to: np.ndarray  # (K,)
    w_t0: np.ndarray  # (K,)
    # mission segment in force (refreshed by Python after Mission.advance)
    m_state: np.ndarray  # (K,) int M_NEW / M_MOVING / M_RENDEZVOUS / M_DONE
    m_t0: np.ndarray  # (K,) s
    m_t1: np.ndarray  # (K,) s
    m_timeout: np.ndarray  # (K,) s
    m_turn_to: np.ndarray  # (K,) rad
    m_psi_start: np.ndarray  # (K,) rad
    seg_adapt: np.ndarray  # (K,) bool: the segment allows speed adaptation
    v_t: np.ndarray  # (K,) mission target speed (m/s)
    w_t: np.ndarray  # (K,) mission target turn rate (rad/s)
    all_inform: np.ndarray  # (K,) bool out: every follower in formation (leader's view)
    due: np.ndarray  # (K,) bool out: Mission.advance must run
    # ladder transition (formations.Ladder)
    lad_on: np.ndarray  # (K,) bool
    lad_t0: np.ndarray  # (K,) s
    lad_len_s: np.ndarray  # (K,) s
    convoy: np.ndarray  # (K,) bool: the formation in force is a convoy
    size_m: np.ndarray  # (K,) L = max slot distance (Eq. 36)
    e_formation: np.ndarray  # (K,) Eq. 36, fraction
    # speed regulator (Eqs. 68-71)
    adapt: np.ndarray  # (K,) bool: speed adaptation on (scenario)
    reg_lam: np.ndarray  # (K,) the regulator's lambda
    restore: np.ndarray  # (K,) 1/s
    lam: np.ndarray  # (K,) commanded speed factor
    impassable: np.ndarray  # (K,) bool
    impassable_new: np.ndarray  # (K,) bool out: became impassable this step
    # signals, flags, reports
    hold_s: np.ndarray  # (K,)
    tol: np.ndarray  # (K, 3) in-formation tolerances (m, m/s, hold s)
    freeze: np.ndarray  # (K,) bool
    rendezvous: np.ndarray  # (K,) bool: the segment in force is a rendezvous
    stall_s: np.ndarray  # (K,)
    resend_s: np.ndarray  # (K,)
    expiry_s: np.ndarray  # (K,)
    last_sent: np.ndarray  # (K,) the oldest of the followers' last sends (s)
    changed: np.ndarray  # (K,) bool out: a signal or flag changed this step


class RoverArrays(NamedTuple):
    """Per-rover state, each (N, ...), in the plant's rover order."""

    tau: np.ndarray  # saturation delay (s)
    sat_time: np.ndarray
    free_time: np.ndarray
    signal_on: np.ndarray  # bool
    report_speed: np.ndarray  # m/s
    speed_prev: np.ndarray  # m/s
    lv_sat: np.ndarray  # bool: the leader's view of each rover's signal
    lv_speed: np.ndarray  # m/s
    latched: np.ndarray  # regulator's per-rover ratio
    reg_active: np.ndarray  # bool
    slot_speed: np.ndarray  # slot mission speed (m/s)
    mass: np.ndarray  # kg


class FollowerArrays(NamedTuple):
    """Per-follower state, each (F, ...)."""

    k: np.ndarray  # 1/s^2
    c: np.ndarray  # 1/s
    p: np.ndarray  # 1/s
    no_estimate: np.ndarray  # bool
    theta: np.ndarray  # (F, 4, 2) estimates
    slot: np.ndarray  # (F, 6) Q_N, Q_S, dQ_N, dQ_S, ddQ_N, ddQ_S in force
    lad: np.ndarray  # (F, 4) ladder r0, r1, a0, a1
    inform_time: np.ndarray
    inform: np.ndarray  # bool
    lv_inform: np.ndarray  # bool: the leader's view
    lv_time: np.ndarray  # s
    last_sent_each: np.ndarray  # s
    sent_sat: np.ndarray  # bool
    sent_inf: np.ndarray  # bool
    best_err: np.ndarray  # m
    best_time: np.ndarray  # s
    stall_reported: np.ndarray  # bool
    stall_new: np.ndarray  # bool out
    e: np.ndarray  # (F, 2)
    e_dot: np.ndarray  # (F, 2)
    V: np.ndarray
    V_dot: np.ndarray
    rates: np.ndarray  # (F, 4, 2)
    frozen: np.ndarray  # bool
    estimating: np.ndarray  # bool
    f_nd: np.ndarray  # (F, 2)


class CommsArrays(NamedTuple):
    """Channels: the down-link ring per fleet, an up-link FIFO per follower, random draws."""

    dn_delay: np.ndarray  # (K,) s
    dn_p: np.ndarray  # (K,) drop probability
    dn_arr: np.ndarray  # (K, C) arrival times
    dn_lead: np.ndarray  # (K, C, MSG_COLS)
    dn_conv: np.ndarray  # (K, C) bool
    dn_slot: np.ndarray  # (F, C, SLOT_COLS)
    dn_head: np.ndarray  # (K,) int
    dn_len: np.ndarray  # (K,) int
    msg_has: np.ndarray  # (K,) bool: a message has been delivered
    msg_lead: np.ndarray  # (K, MSG_COLS) the last delivered message
    msg_conv: np.ndarray  # (K,) bool
    msg_slot: np.ndarray  # (F, SLOT_COLS)
    up_delay: np.ndarray  # (K,) s
    up_p: np.ndarray  # (K,)
    up_buf: np.ndarray  # (F, Cu, REP_COLS)
    up_head: np.ndarray  # (F,) int
    up_len: np.ndarray  # (F,) int
    dn_rand: np.ndarray  # (K, RAND_BLOCK) uniform draws of the down-link
    dn_pos: np.ndarray  # (K,) int next unused draw
    up_rand: np.ndarray  # (K, RAND_BLOCK)
    up_pos: np.ndarray  # (K,) int


class PathArrays(NamedTuple):
    """The leader's path as each fleet's followers record it (convoy), (K, cap, ...)."""

    xy: np.ndarray  # (K, cap, 2)
    psi: np.ndarray  # (K, cap)
    s: np.ndarray  # (K, cap)
    n: np.ndarray  # (K,) int samples


@njit
def _pre(t: float, fl: FleetArrays, rv: RoverArrays, fo: FollowerArrays,
         cm: CommsArrays) -> bool:
    """Before the mission step: the leader receives reports, drops stale flags and sees its
    own signal; the due test of each fleet's mission. Returns whether any fleet is due."""
    any_due = False
    for k in range(fl.rs.shape[0]):
        if not fl.active[k]:
            continue
        r0, a, b = fl.rs[k], fl.fs[k], fl.fe[k]
        # leader: the followers' flags as received (FIFO per follower)
        for f in range(a, b):
            cap = cm.up_buf.shape[1]
            while cm.up_len[f] > 0 and cm.up_buf[f, cm.up_head[f], 0] <= t + 1e-12:
                row = cm.up_buf[f, cm.up_head[f]]
                fo.lv_time[f] = row[1]
                rv.lv_sat[r0 + 1 + f - a] = row[2] != 0.0
                rv.lv_speed[r0 + 1 + f - a] = row[3]
                fo.lv_inform[f] = row[4] != 0.0
                cm.up_head[f] = (cm.up_head[f] + 1) % cap
                cm.up_len[f] -= 1
        # an old flag expires
        for f in range(a, b):
            if t - fo.lv_time[f] > fl.expiry_s[k]:
                rv.lv_sat[r0 + 1 + f - a] = False
                fo.lv_inform[f] = False
        # the leader's own signal is local (Sec. VI.B)
        rv.lv_sat[r0], rv.lv_speed[r0] = rv.signal_on[r0], rv.report_speed[r0]
        every = True
        for f in range(a, b):
            every = every and fo.lv_inform[f]
        fl.all_inform[k] = every
        # the conditions under which Mission.advance changes anything
        st = fl.m_state[k]
        if st == M_NEW:
            due = True
        elif st == M_RENDEZVOUS:
            due = every or t - fl.m_t0[k] >= fl.m_timeout[k]
        elif st == M_MOVING:
            turned = abs(fl.psi_cmd[k] - fl.m_psi_start[k])
            due = (t >= fl.m_t1[k]
                   or turned + abs(fl.w_cmd[k]) * fl.ramp[k] / 2.0 >= fl.m_turn_to[k])
        else:
            due = False
        fl.due[k] = due
        any_due = any_due or due
    return any_due


@njit
def _post(t: float, dt: float, g: float, fl: FleetArrays, rv: RoverArrays, fo: FollowerArrays,
          cm: CommsArrays, path: PathArrays, xy: np.ndarray, v: np.ndarray,
          heading: np.ndarray, yaw_rate: np.ndarray, mu: np.ndarray, beta: np.ndarray,
          f_desired: np.ndarray) -> None:
    """After the mission step: slots, regulator, shaper, leader PI, down-link, follower law.

    Writes every active fleet's desired forces into ``f_desired`` (N, 2).
    """
    for k in range(fl.rs.shape[0]):
        if not fl.active[k]:
            continue
        r0, re, a, b = fl.rs[k], fl.re[k], fl.fs[k], fl.fe[k]
        nf = b - a
        slot = fo.slot[a:b]
        # a ladder moves the slots (Sec. VII)
        if fl.lad_on[k]:
            ladder_slots(t, fl.lad_t0[k], fl.lad_len_s[k], fo.lad[a:b], slot)
            if t >= fl.lad_t0[k] + fl.lad_len_s[k]:
                fl.lad_on[k] = False
                slot[:, 2:6] = 0.0
        v_t, w_t = fl.v_t[k], fl.w_t[k]
        # speed regulator (Eqs. 68-71): lambda from the most limiting report
        enabled = (fl.adapt[k] and fl.m_state[k] != M_DONE and fl.m_state[k] != M_NEW
                   and fl.seg_adapt[k] and not fl.lad_on[k])
        rv.slot_speed[r0] = v_t
        for f in range(nf):  # |v_nd| per slot (coordination.slot_mission_speed)
            rv.slot_speed[r0 + 1 + f] = np.hypot(v_t + w_t * slot[f, 0], w_t * slot[f, 1])
        lam_reg = regulator_kernel(rv.lv_sat[r0:re], rv.lv_speed[r0:re], rv.slot_speed[r0:re],
                                   MIN_SLOT_SPEED_M_S, rv.latched[r0:re], rv.reg_active[r0:re],
                                   fl.reg_lam[k], fl.restore[k], dt, enabled)
        fl.reg_lam[k] = lam_reg
        if enabled and not fl.impassable[k]:
            any_active = False
            lo = np.inf
            for i in range(r0, re):
                any_active = any_active or rv.reg_active[i]
                lo = min(lo, rv.latched[i])
            if any_active and lo < IMPASSABLE_LAMBDA:
                fl.impassable[k] = True
                fl.impassable_new[k] = True
        if fl.impassable[k]:
            lam_reg = 0.0
        if lam_reg < fl.lam[k]:
            fl.lam[k] = max(lam_reg, fl.lam[k] - LAMBDA_DROP_PER_S * dt)
        else:
            fl.lam[k] = lam_reg
        # command shaper (mission.CommandShaper.step)
        acc = fl.accel[k]
        dv = v_t - fl.v_shaped[k]
        fl.v_shaped[k] += max(-acc * dt, min(acc * dt, dv))
        if w_t != fl.w_to[k]:
            fl.w_from[k], fl.w_to[k], fl.w_t0[k] = fl.w_shaped[k], w_t, t
        ramp = fl.ramp[k]
        x = 1.0 if ramp <= 0 else min(1.0, max(0.0, (t - fl.w_t0[k]) / ramp))
        fl.w_shaped[k] = fl.w_from[k] + (fl.w_to[k] - fl.w_from[k]) * x * x * (3.0 - 2.0 * x)
        fl.v_cmd[k] = fl.lam[k] * fl.v_shaped[k]  # v_bar_0d = lambda v_0d   (Eqs. 69, 71)
        fl.w_cmd[k] = fl.lam[k] * fl.w_shaped[k]  # omega_bar_0d = lambda omega_0d   (Eq. 70)
        fl.psi_cmd[k] += fl.w_cmd[k] * dt  # psi_0d = psi_0d^preturn + int omega_0d dt (Eq. 28)
        # leader: PI on velocity (Eqs. 26-29), saturation (Eq. 30), own turn rate
        sense = fl.sense[k]
        _leader_kernel(fl.v_cmd[k], fl.psi_cmd[k], v[r0:r0 + 1], heading[r0],
                       fl.integral[k:k + 1], fl.k_p[k:k + 1], fl.k_i[k:k + 1],
                       fl.fmax_per_kg[k:k + 1], dt, sense, fl.f0d[k:k + 1], fl.f0[k:k + 1],
                       fl.a0[k:k + 1], yaw_rate[r0])
        for j in range(2):
            f_desired[r0, j] = fl.f0d[k, j] * rv.mass[r0]
        # down-link: the leader's state and the slots in force (channels.Channel)
        dropped = False
        if cm.dn_p[k] > 0.0:
            dropped = cm.dn_rand[k, cm.dn_pos[k]] < cm.dn_p[k]
            cm.dn_pos[k] += 1
        if not dropped and nf > 0:  # (with no follower, nobody ever receives it)
            if cm.dn_delay[k] <= 0.0:
                _pack(cm.msg_lead[k], xy[r0], v[r0], fl.f0[k], heading[r0], sense, fl.a0[k])
                cm.msg_slot[a:b] = slot
                cm.msg_conv[k] = fl.convoy[k]
                cm.msg_has[k] = True
            else:
                cap = cm.dn_arr.shape[1]
                if cm.dn_len[k] == cap:
                    raise RuntimeError("down-link ring full")
                i = (cm.dn_head[k] + cm.dn_len[k]) % cap
                cm.dn_arr[k, i] = t + cm.dn_delay[k]
                _pack(cm.dn_lead[k, i], xy[r0], v[r0], fl.f0[k], heading[r0], sense, fl.a0[k])
                cm.dn_slot[a:b, i] = slot
                cm.dn_conv[k, i] = fl.convoy[k]
                cm.dn_len[k] += 1
        if nf == 0:
            continue
        cap = cm.dn_arr.shape[1]
        while cm.dn_len[k] > 0 and cm.dn_arr[k, cm.dn_head[k]] <= t + 1e-12:
            i = cm.dn_head[k]
            cm.msg_lead[k] = cm.dn_lead[k, i]
            cm.msg_slot[a:b] = cm.dn_slot[a:b, i]
            cm.msg_conv[k] = cm.dn_conv[k, i]
            cm.msg_has[k] = True
            cm.dn_head[k] = (i + 1) % cap
            cm.dn_len[k] -= 1
        if not cm.msg_has[k]:
            f_desired[r0 + 1:re] = 0.0  # nothing received yet (delay, loss): followers wait
            continue
        # followers see only the message
        m = cm.msg_lead[k:k + 1]
        m_r0, m_v0, m_f0 = m[:, 0:2], m[:, 2:4], m[:, 4:6]
        m_psi, m_w, m_wd, m_a0 = m[:, 6], m[:, 7], m[:, 8], m[:, 9:11]
        ms = cm.msg_slot[a:b]
        if not cm.msg_conv[k]:
            q, q_d, q_dd = slot_q(ms[:, 0], ms[:, 1], ms[:, 2], ms[:, 3], ms[:, 4], ms[:, 5],
                                  m_psi, m_w, m_wd)
        else:
            n = path_add(path.xy[k], path.psi[k], path.s[k], path.n[k], m[0, 0], m[0, 1],
                         m[0, 6], 0.01)
            path.n[k] = n
            q, q_d, q_dd = _convoy_kernel(path.s[k, :n], path.xy[k, :n], path.psi[k, :n], m_r0,
                                          m_v0, m_a0, m[0, 6], ms[:, 1])
        total = _follower_kernel(m_r0, m_v0, m_f0, m_psi, q, q_d, q_dd, xy[r0 + 1:re],
                                 v[r0 + 1:re], heading[r0 + 1:re], fo.theta[a:b], fo.k[a:b],
                                 fo.c[a:b], fo.p[a:b], g, mu[r0 + 1:re], mu[r0:r0 + 1],
                                 beta[r0 + 1:re], beta[r0:r0 + 1], fo.f_nd[a:b], fo.e[a:b],
                                 fo.e_dot[a:b], fo.V[a:b], fo.V_dot[a:b], fo.rates[a:b])
        fl.e_formation[k] = total / fl.size_m[k]  # Eq. 36
        for f in range(nf):
            for j in range(2):
                f_desired[r0 + 1 + f, j] = fo.f_nd[a + f, j] * rv.mass[r0 + 1 + f]


@njit
def _pack(row: np.ndarray, r0: np.ndarray, v0: np.ndarray, f0: np.ndarray, psi0: float,
          sense: np.ndarray, a0: np.ndarray) -> None:
    """One leader message row (MSG_COLS)."""
    row[0], row[1], row[2], row[3], row[4], row[5] = r0[0], r0[1], v0[0], v0[1], f0[0], f0[1]
    row[6], row[7], row[8], row[9], row[10] = psi0, sense[0], sense[1], a0[0], a0[1]


@njit
def _after(t: float, dt: float, fl: FleetArrays, rv: RoverArrays, fo: FollowerArrays,
           cm: CommsArrays, sat: np.ndarray, f_applied: np.ndarray, heading: np.ndarray,
           speed: np.ndarray) -> bool:
    """After the physics: signals and flags, stall watch, reports, estimators.

    Returns whether any fleet has a signal or flag change or a stall to report.
    """
    news = False
    for k in range(fl.rs.shape[0]):
        if not fl.active[k]:
            continue
        r0, re, a, b = fl.rs[k], fl.re[k], fl.fs[k], fl.fe[k]
        tol = fl.tol[k]
        changed = flags_kernel(sat[r0:re], f_applied[r0:re], heading[r0:re], speed[r0:re],
                               rv.speed_prev[r0:re], fo.e[a:b], fo.e_dot[a:b], fl.v_cmd[k],
                               rv.tau[r0:re], fl.hold_s[k], dt, rv.sat_time[r0:re],
                               rv.free_time[r0:re], rv.signal_on[r0:re],
                               rv.report_speed[r0:re], tol[0], tol[1], tol[2],
                               fo.inform_time[a:b], fo.inform[a:b])
        fl.changed[k] = changed
        news = news or changed
        if b == a:
            continue
        if fl.rendezvous[k]:  # Simulation._stall
            for f in range(a, b):
                err = np.hypot(fo.e[f, 0], fo.e[f, 1])
                if err < 0.99 * fo.best_err[f]:
                    fo.best_err[f], fo.best_time[f] = err, t
                if (not fo.inform[f] and t - fo.best_time[f] >= fl.stall_s[k]
                        and not fo.stall_reported[f]):
                    fo.stall_reported[f] = True
                    fo.stall_new[f] = True
                    news = True
        resend = fl.resend_s[k]
        if changed or t - fl.last_sent[k] >= resend - 1e-12:
            # a flag changed (event-triggered) or the periodic resend is due
            oldest = np.inf
            cap = cm.up_buf.shape[1]
            for f in range(a, b):
                r = r0 + 1 + f - a
                due = t - fo.last_sent_each[f] >= resend - 1e-12
                if changed:
                    due = (due or rv.signal_on[r] != fo.sent_sat[f]
                           or fo.inform[f] != fo.sent_inf[f])
                if due:
                    keep = True
                    if cm.up_p[k] > 0.0:
                        keep = cm.up_rand[k, cm.up_pos[k]] >= cm.up_p[k]
                        cm.up_pos[k] += 1
                    if keep:
                        if cm.up_len[f] == cap:
                            raise RuntimeError("up-link FIFO full")
                        i = (cm.up_head[f] + cm.up_len[f]) % cap
                        row = cm.up_buf[f, i]
                        row[0], row[1] = t + cm.up_delay[k], t
                        row[2] = 1.0 if rv.signal_on[r] else 0.0
                        row[3] = rv.report_speed[r]
                        row[4] = 1.0 if fo.inform[f] else 0.0
                        cm.up_len[f] += 1
                    fo.last_sent_each[f] = t
                    fo.sent_sat[f] = rv.signal_on[r]
                    fo.sent_inf[f] = fo.inform[f]
                oldest = min(oldest, fo.last_sent_each[f])
            fl.last_sent[k] = oldest
        if cm.msg_has[k]:
            for f in range(a, b):  # halted while saturated (Sec. VI.A)
                fo.frozen[f] = (fl.freeze[k] and sat[r0 + 1 + f - a]) or fo.no_estimate[f]
                fo.estimating[f] = not fo.frozen[f]
            _estimate_kernel(fo.theta[a:b], fo.rates[a:b], fo.frozen[a:b], dt)
    return news


def _ring_capacity(delays_s: np.ndarray, dt: float) -> int:
    """Entries a FIFO with these delays can hold in flight (one message per step)."""
    return int(math.ceil(float(np.max(delays_s, initial=0.0)) / dt)) + 4


class FleetLoop:
    """The controllers of the fleets ``scs`` (with terrains ``tms``) of one plant, whose
    rovers are ``slices`` of it: ``run()`` returns one Result per fleet, each as
    :meth:`Simulation.run` returns it alone."""

    def __init__(self, plant, scs: Sequence[Scenario], tms: Sequence[TerrainMap],
                 slices: Sequence[slice]) -> None:
        self.plant, self.scs, self.tms = plant, list(scs), list(tms)
        self.kk = kk = len(scs)
        self.dt = dt = float(plant.dt)
        self.g = float(scs[0].physics.g_m_s2)
        n_all = plant.n
        nfs = [sl.stop - sl.start - 1 for sl in slices]
        f_start = np.concatenate([[0], np.cumsum(nfs)]).astype(np.int64)
        nf_all = int(f_start[-1])
        self.names = [tuple(r.name for r in sc.rovers) for sc in scs]
        self.slices = list(slices)
        z, zi, zb = np.zeros, (lambda n: np.zeros(n, dtype=np.int64)), (lambda n: np.zeros(n, bool))
        lead = [sc.rovers[0] for sc in scs]
        mass = plant.mass_kg.copy()
        rs = np.array([sl.start for sl in slices], dtype=np.int64)
        co = [sc.coordination for sc in scs]
        cm = [sc.comms for sc in scs]
        self.fl = FleetArrays(
            rs=rs, re=np.array([sl.stop for sl in slices], dtype=np.int64),
            fs=f_start[:-1].copy(), fe=f_start[1:].copy(), active=zb(kk),
            k_p=np.array([r.k_p_s1 for r in lead]), k_i=np.array([r.k_i_s2 for r in lead]),
            fmax_per_kg=plant.f_max_n[rs] / mass[rs], integral=z((kk, 2)), sense=z((kk, 4)),
            a0=z((kk, 2)), f0d=z((kk, 2)), f0=z((kk, 2)),
            accel=np.array([sc.shaping.accel_m_s2 for sc in scs], dtype=float),
            ramp=np.array([sc.shaping.turn_ramp_s for sc in scs], dtype=float),
            v_shaped=z(kk), w_shaped=z(kk), v_cmd=z(kk), w_cmd=z(kk),
            psi_cmd=np.array([np.deg2rad(r.start_heading_deg) for r in lead], dtype=float),
            w_from=z(kk), w_to=z(kk), w_t0=np.full(kk, -np.inf),
            m_state=np.full(kk, M_NEW, dtype=np.int64), m_t0=z(kk), m_t1=z(kk),
            m_timeout=z(kk), m_turn_to=np.full(kk, np.inf), m_psi_start=z(kk),
            seg_adapt=zb(kk), v_t=z(kk), w_t=z(kk), all_inform=zb(kk), due=zb(kk),
            lad_on=zb(kk), lad_t0=z(kk), lad_len_s=np.ones(kk), convoy=zb(kk), size_m=np.ones(kk),
            e_formation=z(kk), adapt=np.array([c.speed_adaptation for c in co], dtype=bool),
            reg_lam=np.ones(kk), restore=np.array([c.restore_per_s for c in co], dtype=float),
            lam=np.ones(kk), impassable=zb(kk), impassable_new=zb(kk),
            hold_s=np.array([c.hold_s for c in co], dtype=float),
            tol=np.array([(c.in_formation_tol_m, c.in_formation_tol_m_s, c.in_formation_hold_s)
                          for c in co], dtype=float).reshape(kk, 3),
            freeze=np.array([c.freeze_estimates for c in co], dtype=bool), rendezvous=zb(kk),
            stall_s=np.array([c.stall_s for c in co], dtype=float),
            resend_s=np.array([c.resend_s for c in cm], dtype=float),
            expiry_s=np.array([c.expiry_s for c in cm], dtype=float),
            last_sent=np.full(kk, -np.inf), changed=zb(kk))
        self.rv = RoverArrays(
            tau=np.array([r.saturation_delay_s for sc in scs for r in sc.rovers], dtype=float),
            sat_time=z(n_all), free_time=z(n_all), signal_on=zb(n_all), report_speed=z(n_all),
            speed_prev=z(n_all), lv_sat=zb(n_all), lv_speed=z(n_all),
            latched=np.full(n_all, np.inf), reg_active=zb(n_all), slot_speed=z(n_all), mass=mass)
        fol = [r for sc in scs for r in sc.rovers[1:]]
        theta = z((nf_all, 4, 2))
        if fol:
            theta[:, 0:2, :] = np.array([r.mu_hat0 for r in fol])[:, None, None]
            theta[:, 2:4, :] = np.array([r.beta_hat0_s_per_m for r in fol])[:, None, None]
        self.fo = FollowerArrays(
            k=np.array([r.k_s2 for r in fol], dtype=float),
            c=np.array([r.c_s1 for r in fol], dtype=float),
            p=np.array([r.p_s1 for r in fol], dtype=float),
            no_estimate=~np.array([r.estimate for r in fol], dtype=bool), theta=theta,
            slot=z((nf_all, SLOT_COLS)), lad=z((nf_all, 4)), inform_time=z(nf_all),
            inform=zb(nf_all), lv_inform=zb(nf_all), lv_time=np.full(nf_all, -np.inf),
            last_sent_each=np.full(nf_all, -np.inf), sent_sat=zb(nf_all), sent_inf=zb(nf_all),
            best_err=np.full(nf_all, np.inf), best_time=z(nf_all), stall_reported=zb(nf_all),
            stall_new=zb(nf_all), e=z((nf_all, 2)), e_dot=z((nf_all, 2)), V=z(nf_all),
            V_dot=z(nf_all), rates=z((nf_all, 4, 2)), frozen=zb(nf_all), estimating=zb(nf_all),
            f_nd=z((nf_all, 2)))
        dn_delay = np.array([c.leader_to_followers.delay_s for c in cm], dtype=float)
        up_delay = np.array([c.followers_to_leader.delay_s for c in cm], dtype=float)
        cd, cu = _ring_capacity(dn_delay, dt), _ring_capacity(up_delay, dt)
        self.cm = CommsArrays(
            dn_delay=dn_delay, dn_p=np.array([c.leader_to_followers.drop_probability for c in cm],
                                             dtype=float),
            dn_arr=z((kk, cd)), dn_lead=z((kk, cd, MSG_COLS)), dn_conv=zb((kk, cd)),
            dn_slot=z((nf_all, cd, SLOT_COLS)), dn_head=zi(kk), dn_len=zi(kk), msg_has=zb(kk),
            msg_lead=z((kk, MSG_COLS)), msg_conv=zb(kk), msg_slot=z((nf_all, SLOT_COLS)),
            up_delay=up_delay,
            up_p=np.array([c.followers_to_leader.drop_probability for c in cm], dtype=float),
            up_buf=z((nf_all, cu, REP_COLS)), up_head=zi(nf_all), up_len=zi(nf_all),
            dn_rand=z((kk, RAND_BLOCK)), dn_pos=np.full(kk, RAND_BLOCK, dtype=np.int64),
            up_rand=z((kk, RAND_BLOCK)), up_pos=np.full(kk, RAND_BLOCK, dtype=np.int64))
        # each lossy channel draws from its fleet's own Generator, as Channel/LinkBank do
        self._rng = [(np.random.default_rng(_seed(sc.seed, 0)) if cm[i].leader_to_followers
                      .drop_probability > 0 else None,
                      np.random.default_rng(_seed(sc.seed, 1)) if cm[i].followers_to_leader
                      .drop_probability > 0 else None) for i, sc in enumerate(scs)]
        self._nf = np.array(nfs, dtype=np.int64)
        self._refill(0)
        self.path = PathArrays(xy=z((kk, 4096, 2)), psi=z((kk, 4096)), s=z((kk, 4096)),
                               n=zi(kk))
        # Python-side state, touched only when something happens
        self.missions = [Mission(sc) for sc in scs]
        self.segment: list = [None] * kk
        self.formation: list = [None] * kk
        self.finished = np.zeros(kk, dtype=bool)
        self.events: list[list[Event]] = [[] for _ in range(kk)]
        self._signal_prev = np.zeros(n_all, dtype=bool)
        self._inform_prev = np.zeros(nf_all, dtype=bool)
        self._touching = np.zeros(n_all, dtype=bool)
        self._fleet_of_rover = np.repeat(np.arange(kk), [sl.stop - sl.start for sl in slices])
        for k, sc in enumerate(scs):
            self._set_formation(k, sc.formation)
        self.f_desired = np.zeros((n_all, 2))

    # -- rare, per fleet ---------------------------------------------------------------
    def _refill(self, _step: int) -> None:
        """Top up the random draws of lossy channels that could run out in a step."""
        cm = self.cm
        for k, (dn, up) in enumerate(self._rng):
            for gen, buf, pos, need in ((dn, cm.dn_rand, cm.dn_pos, 1),
                                        (up, cm.up_rand, cm.up_pos, int(self._nf[k]))):
                if gen is None or pos[k] + need <= RAND_BLOCK:
                    continue
                left = buf[k, pos[k]:].copy()
                buf[k, :left.size] = left
                buf[k, left.size:] = gen.random(RAND_BLOCK - left.size)
                pos[k] = 0
        # steps until some lossy channel could run out again
        lossy = [(RAND_BLOCK - cm.dn_pos[k], RAND_BLOCK - cm.up_pos[k], max(1, self._nf[k]))
                 for k, (dn, up) in enumerate(self._rng) if dn is not None or up is not None]
        self._next_refill = _step + min((min(d, u // n) for d, u, n in lossy), default=1 << 62)

    def _event(self, k: int, t: float, kind: str, rover: str, value: float, text: str) -> None:
        self.events[k].append(Event(t, kind, rover, float(value), text))

    def _set_formation(self, k: int, formation, t_s: float = 0.0, ladder_s: float = 0.0) -> None:
        """Simulation._set_formation for fleet k."""
        fl, fo = self.fl, self.fo
        a, b = int(fl.fs[k]), int(fl.fe[k])
        nf = b - a
        q_n, q_s = slots(formation, nf)
        if ladder_s > 0 and nf:
            lad = Ladder(fo.slot[a:b, 0].copy(), fo.slot[a:b, 1].copy(), q_n, q_s, t_s, ladder_s)
            fo.lad[a:b] = lad.table()
            fl.lad_on[k], fl.lad_t0[k], fl.lad_len_s[k] = True, lad.t0, lad.T
        else:
            fl.lad_on[k] = False
            fo.slot[a:b, 0], fo.slot[a:b, 1] = q_n, q_s
            fo.slot[a:b, 2:6] = 0.0
        self.formation[k] = formation
        fl.convoy[k] = formation.shape == "convoy"
        fl.size_m[k] = max(float(np.max(np.hypot(q_n, q_s))), 1e-9) if nf else 1.0

    def _advance(self, k: int, t: float) -> None:
        """Mission.advance for a due fleet, and what a new segment changes (as Simulation)."""
        fl, m = self.fl, self.missions[k]
        seg = m.advance(t, bool(fl.all_inform[k]), float(fl.psi_cmd[k]), float(fl.w_cmd[k]),
                        float(fl.ramp[k]))
        if m.events:
            for te, kind, text in m.drain_events():
                self._event(k, te, kind, "", -1 if seg is None else seg.index, text)
        if seg is not self.segment[k]:
            self.segment[k] = seg
            if seg is not None and seg.formation is not self.formation[k]:
                ladder = 0.0
                if seg.kind == "switch" and seg.transition == "ladder":
                    ladder = seg.t1_s - seg.t0_s
                self._set_formation(k, seg.formation, t, ladder)
                sl = self.slices[k]
                self.rv.latched[sl], self.rv.reg_active[sl] = np.inf, False  # regulator.reset()
            if seg is None:
                self.finished[k] = True
        if seg is None:
            fl.m_state[k], fl.v_t[k], fl.w_t[k] = M_DONE, 0.0, 0.0
            fl.seg_adapt[k] = fl.rendezvous[k] = False
            return
        fl.m_state[k] = M_RENDEZVOUS if seg.kind == "rendezvous" else M_MOVING
        fl.m_t0[k], fl.m_t1[k], fl.m_timeout[k] = seg.t0_s, seg.t1_s, seg.timeout_s
        fl.m_turn_to[k], fl.m_psi_start[k] = seg.turn_to_rad, m.psi_start
        fl.seg_adapt[k], fl.rendezvous[k] = seg.adapt, seg.kind == "rendezvous"
        fl.v_t[k], fl.w_t[k] = seg.speed_m_s, seg.turn_rate_rad_s

    def _impassable_events(self, t: float) -> None:
        fl, rv = self.fl, self.rv
        for k in np.flatnonzero(fl.impassable_new):
            sl = self.slices[k]
            i = int(np.argmin(rv.latched[sl])) if rv.reg_active[sl].any() else -1
            who = self.names[k][i]
            self._event(k, t, "impassable", who, rv.lv_speed[sl][i],
                        f"{who} cannot move on this terrain (saturated at ~0 m/s): the fleet stops")
        fl.impassable_new[:] = False

    def _collision_events(self, t: float) -> None:
        plant = self.plant
        if not (plant.data.ncon or self._touching.any()):
            return
        now = plant.contacts()
        speed = plant.observe().speed_m_s
        for i in np.flatnonzero(now & ~self._touching & self.fl.active[self._fleet_of_rover]):
            k = int(self._fleet_of_rover[i])
            name = self.names[k][i - self.slices[k].start]
            self._event(k, t, "collision", name, float(speed[i]),
                        f"{name} touches an obstacle at {speed[i]:.2f} m/s")
        self._touching = now.copy()

    def _flag_events(self, t: float) -> None:
        """Simulation._signals' and _stall's events, for the fleets where something changed."""
        fl, rv, fo = self.fl, self.rv, self.fo
        speed = self.plant.observe().speed_m_s
        for k in np.flatnonzero(fl.changed & fl.active):
            sl, names = self.slices[k], self.names[k]
            a, b = int(fl.fs[k]), int(fl.fe[k])
            on, prev = rv.signal_on[sl], self._signal_prev[sl]
            for i in np.flatnonzero(on != prev):
                s = speed[sl][i]
                self._event(k, t, "saturation_reported" if on[i] else "saturation_cleared",
                            names[i], s, f"{names[i]} {'saturated' if on[i] else 'unsaturated'} "
                            f"at {s:.3f} m/s")
            inf, iprev = fo.inform[a:b], self._inform_prev[a:b]
            for i in np.flatnonzero(inf & ~iprev):
                self._event(k, t, "in_formation", names[i + 1], float(np.hypot(*fo.e[a + i])),
                            f"{names[i + 1]} in formation")
            prev[:] = on
            iprev[:] = inf
        for f in np.flatnonzero(fo.stall_new):
            k = int(np.searchsorted(fl.fe, f, side="right"))
            name = self.names[k][f - int(fl.fs[k]) + 1]
            err = float(np.hypot(fo.e[f, 0], fo.e[f, 1]))
            self._event(k, t, "rendezvous_stalled", name, err,
                        f"{name} makes no progress towards its slot ({err:.2f} m away for "
                        f"{fl.stall_s[k]:g} s): blocked? the leader keeps waiting")
        fo.stall_new[:] = False

    # -- the run -------------------------------------------------------------------------
    def run(self, duration_s: float | None = None, log_every: int = 1) -> list[Result]:
        """Run every fleet as :meth:`Simulation.run` would alone (until its mission ends, or
        ``duration_s``); a fleet that is done holds still (zero force) while the others go on.
        """
        fl, rv, fo, cm, path, plant, dt = self.fl, self.rv, self.fo, self.cm, self.path, \
            self.plant, self.dt
        steps = np.zeros(self.kk, dtype=np.int64)
        until_end = np.zeros(self.kk, dtype=bool)
        for k, sc in enumerate(self.scs):
            total = sc.total_duration_s() if duration_s is None else duration_s
            until_end[k] = duration_s is None and sc.duration_s <= 0
            steps[k] = int(round(total / dt))
        rows_of = np.where(steps > 0, (steps - 1) // log_every + 1, 0)
        log = _BatchLog(int(rows_of.max(initial=0)), plant.n, self.kk, len(fo.k))
        fl.active[:] = steps > 0
        rows_run = np.zeros(self.kk, dtype=np.int64)
        obs = plant.observe()
        xy, v, heading, speed = obs.xy_m, obs.v_m_s, obs.heading_rad, obs.speed_m_s
        mu, beta, yaw = obs.mu, obs.beta_s_per_m, plant.yaw_rate_rad_s
        f_desired, f_applied = self.f_desired, plant.f_applied_n
        phase = np.full(self.kk, -1, dtype=np.int32)
        k = row = 0
        while fl.active.any():
            t = plant.observe().t_s
            logged = k % log_every == 0
            if logged:
                log.before(row, t, obs, fo.theta)
            if k >= self._next_refill:
                self._refill(k)
            if path.n.max() >= path.s.shape[1] - 1:
                self._grow_path()
            if _pre(t, fl, rv, fo, cm):
                for i in np.flatnonzero(fl.due):
                    self._advance(int(i), t)
                    seg = self.segment[i]
                    phase[i] = seg.index if seg is not None else -1
            _post(t, dt, self.g, fl, rv, fo, cm, self.path, xy, v, heading, yaw, mu, beta,
                  f_desired)
            if fl.impassable_new.any():
                self._impassable_events(t)
            sat = plant.step(f_desired)
            self._collision_events(t)
            if _after(t, dt, fl, rv, fo, cm, sat, f_applied, heading, speed):
                self._flag_events(t)
            if logged:
                log.after(row, f_desired, f_applied, sat, rv.signal_on, fl, fo, phase)
                row += 1
            stop = fl.active & ((k + 1 >= steps) | (until_end & self.finished))
            for i in np.flatnonzero(fl.active):
                if self.missions[i].aborted:
                    stop[i] = True
            for i in np.flatnonzero(stop):
                fl.active[i] = False
                f_desired[self.slices[i]] = 0.0  # done: hold still
                rows_run[i] = row
            k += 1
        return [self._result(i, log, int(rows_run[i])) for i in range(self.kk)]

    def _grow_path(self) -> None:
        p = self.path
        cap = p.s.shape[1]
        grown = PathArrays(xy=np.zeros((self.kk, 2 * cap, 2)), psi=np.zeros((self.kk, 2 * cap)),
                           s=np.zeros((self.kk, 2 * cap)), n=p.n)
        grown.xy[:, :cap], grown.psi[:, :cap], grown.s[:, :cap] = p.xy, p.psi, p.s
        self.path = grown

    def _result(self, k: int, log: _BatchLog, rows: int) -> Result:
        """Fleet k's own Result: its rows, its rovers, its followers (copies)."""
        sc, fl = self.scs[k], self.fl
        sl = self.slices[k]
        fsl = slice(int(fl.fs[k]), int(fl.fe[k]))
        res = Result.empty(self.names[k], 0, self.tms[k].zone_names())
        for name, value in vars(log).items():
            if name == "rows":
                continue
            part = value[:rows]
            if value.ndim > 1:
                part = part[:, {"n": sl, "k": k, "f": fsl}[log.AXIS[name]]]
            setattr(res, name, np.ascontiguousarray(part))
        res.phase_kinds = {i: ph.kind for i, ph in enumerate(sc.phases)} | {-1: "done"}
        res.events = list(self.events[k])
        res.aborted = self.missions[k].aborted
        return res


class _BatchLog:
    """The logged rows of all fleets at once, (T, N | K | F, ...); split per fleet at the end.
    Field names are those of :class:`rover_mj.sim.Result`."""

    #: which axis each field's second dimension runs over: rovers, fleets or followers
    AXIS = {"xy_m": "n", "v_m_s": "n", "heading_rad": "n", "f_desired_n": "n",
            "f_applied_n": "n", "saturated": "n", "signal": "n", "mu": "n",
            "beta_s_per_m": "n", "zone": "n", "e_m": "f", "e_dot_m_s": "f", "theta": "f",
            "estimating": "f", "in_formation": "f", "lyapunov": "f", "lyapunov_rate": "f",
            "formation_error": "k", "v_cmd_m_s": "k", "omega_cmd_rad_s": "k",
            "psi_cmd_rad": "k", "v_mission_m_s": "k", "omega_mission_rad_s": "k",
            "speed_factor": "k", "phase": "k", "q_n_m": "f", "q_s_m": "f"}

    def __init__(self, rows: int, n: int, kk: int, nf: int) -> None:
        z = np.zeros
        self.rows = rows
        self.t_s = z(rows)
        self.xy_m, self.v_m_s, self.heading_rad = z((rows, n, 2)), z((rows, n, 2)), z((rows, n))
        self.f_desired_n, self.f_applied_n = z((rows, n, 2)), z((rows, n, 2))
        self.saturated, self.signal = z((rows, n), bool), z((rows, n), bool)
        self.mu, self.beta_s_per_m = z((rows, n)), z((rows, n))
        self.zone = z((rows, n), np.int32)
        self.e_m, self.e_dot_m_s, self.theta = z((rows, nf, 2)), z((rows, nf, 2)), \
            z((rows, nf, 4, 2))
        self.estimating, self.in_formation = z((rows, nf), bool), z((rows, nf), bool)
        self.lyapunov, self.lyapunov_rate = z((rows, nf)), z((rows, nf))
        self.formation_error, self.v_cmd_m_s = z((rows, kk)), z((rows, kk))
        self.omega_cmd_rad_s, self.psi_cmd_rad = z((rows, kk)), z((rows, kk))
        self.v_mission_m_s, self.omega_mission_rad_s = z((rows, kk)), z((rows, kk))
        self.speed_factor, self.phase = z((rows, kk)), z((rows, kk), np.int32)
        self.q_n_m, self.q_s_m = z((rows, nf)), z((rows, nf))

    def before(self, row: int, t: float, obs, theta: np.ndarray) -> None:
        """What a step acts on: the observation and the estimates it uses."""
        self.t_s[row] = t
        self.xy_m[row], self.v_m_s[row], self.heading_rad[row] = obs.xy_m, obs.v_m_s, \
            obs.heading_rad
        self.mu[row], self.beta_s_per_m[row], self.zone[row] = obs.mu, obs.beta_s_per_m, obs.zone
        self.theta[row] = theta

    def after(self, row: int, f_desired, f_applied, sat, signal, fl: FleetArrays,
              fo: FollowerArrays, phase: np.ndarray) -> None:
        """What a step computed."""
        self.f_desired_n[row], self.f_applied_n[row] = f_desired, f_applied
        self.saturated[row], self.signal[row] = sat, signal
        self.v_cmd_m_s[row], self.omega_cmd_rad_s[row] = fl.v_cmd, fl.w_cmd
        self.psi_cmd_rad[row] = fl.psi_cmd
        self.v_mission_m_s[row], self.omega_mission_rad_s[row] = fl.v_t, fl.w_t
        self.speed_factor[row], self.phase[row] = fl.lam, phase
        self.formation_error[row] = fl.e_formation
        self.e_m[row], self.e_dot_m_s[row] = fo.e, fo.e_dot
        self.estimating[row], self.in_formation[row] = fo.estimating, fo.inform
        self.lyapunov[row], self.lyapunov_rate[row] = fo.V, fo.V_dot
        self.q_n_m[row], self.q_s_m[row] = fo.slot[:, 0], fo.slot[:, 1]
