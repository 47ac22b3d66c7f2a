"""The controllers of K fleets as arrays over every rover of every fleet (rover_mj.batch).

:class:`rover_mj.sim.Simulation` runs one fleet with Python objects per step (channels
carrying message objects, the mission, the shaper, the regulator). Here the same laws
and the same coordination run for all fleets of a batch at once: the state of every
fleet lives in flat arrays (per fleet (K, ...), per rover (N, ...), per follower (F, ...),
with each fleet's index ranges), and each control step is three stages over all fleets
(:func:`_pre`, :func:`_post` before the physics, :func:`_after` after it), inlined into the
compiled loop :func:`_run` (docs/mission-loop.md, "The stages inlined into the loop"). They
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
  Generator (the same numbers, in the same order, as one draw per lossy follower and
  message down and one per lossy report row up: tests/oracle_parts.py's Broadcast and
  LinkBank);
* a convoy path's buffer is full: doubled.

Channels keep their semantics: the down-link (leader state, every step: one ring per fleet,
each follower reading it after its own delay, or losing a message on its own draw) and the
up-links (follower reports, on change and every ``resend_s``: a FIFO per follower with its
own delay and loss); a zero-delay lossless link delivers in the same step (down) or the
next (up), as the oracle's channels do (tests/oracle_parts.py). No object is exchanged: a
message is a row of floats.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
from collections.abc import Callable, Sequence

import numpy as np

from .channels import stream_seed
from .coordination import IMPASSABLE_LAMBDA, MIN_SLOT_SPEED_M_S, flags_kernel, regulator_kernel
from .fleet_laws import (
    LAMBDA_DROP_PER_S,
    REST_SPEED_M_S,
    convoy_into,
    follower_kernel,
    leader_kernel,
    travel_heading,
    true_error_sum,
)
from .formations import Ladder, formation_size_m, ladder_slots, path_add, slot_q_into, slots
from .laws._jit import compile_once, njit_hot, njit_inline
from .laws.follower import ADAPTATION, robust_estimators_inplace
from .laws.planar import norm2
from .mission import Mission
from .plant_kernel import data_time, physics_step, warning_count
from .record import AXIS, FIELD_NAMES, Event, LogLayout, Result, rover_event
from .route import PIECE_COLS, route_reference, run_length_key, run_time_s, run_times_s
from .scenario import Scenario, check_starts_clear, follower_links
from .sensing import DRAWS, STATE_COLS, sense_kernel, sensing_params
from .terrain import TerrainMap

#: mission states of the compiled due test (mirrors Mission.advance's conditions)
M_NEW, M_MOVING, M_RENDEZVOUS, M_DONE = 0, 1, 2, 3
#: columns of a leader message row: r0 (2), v0 (2), f0 (2), psi0, omega0, omega0_dot, a0 (2),
#: at rest (1.0 or 0.0)
MSG_COLS = 12
#: columns of a follower's slot row in a message: Q_N, Q_S, their rates and accelerations
SLOT_COLS = 6
#: columns of a follower report in an up-link FIFO: arrival, t_s, saturated, speed, in_formation
REP_COLS = 5
#: random draws kept per fleet and channel (refilled in blocks)
RAND_BLOCK = 4096
#: normal draws kept per fleet for its sensing models (>= DRAWS x its rovers)
SENSE_BLOCK = 1 << 13
#: convoy path samples kept per follower before the buffer doubles (41 m at 1 cm)
PATH_CAPACITY = 4096
#: a stop request is polled after every this many steps (FleetLoop.drive)
STOP_POLL_STEPS = 100
#: the largest log a run may hold in memory (bytes): the whole run's rows are kept until
#: its end (docs/scenarios.md, "Limits"); a longer run is refused before it starts, unless
#: it is bounded (``drive(bounded=True)``: a sliding window and a digest, rover_mj.digest)
MAX_LOG_BYTES = 8 << 30
#: a bounded run's sliding log holds this many blocks (and one block and a row of history)
WINDOW_BLOCKS = 8
#: the most steps a run may take (2^40 at 1 ms is 35 years of simulated time)
MAX_STEPS = 1 << 40
#: a rover that can tip (wheeled) is checked after every this many steps, and ...
TIP_POLL_STEPS = 100
#: ... has tipped once its chassis leans this far from the vertical (rad): a ``tipped`` event
TIP_ANGLE_RAD = math.radians(60.0)
#: CPython's GIL switch interval while the sinks write in their own thread (s)
SINK_SWITCH_INTERVAL_S = 1e-4
#: status bits of the compiled calls
POST_IMPASSABLE, POST_PATH_FULL, POST_STALE = 1, 2, 4
AFTER_NEWS, AFTER_STOPPED = 1, 2


# -- the packed state --------------------------------------------------------------------
# Each kind of state is one 2-D array per dtype, a row per fleet (K), rover (N) or follower
# (F), a column (or a run of columns) per quantity: a compiled call then unpacks a dozen
# arrays, not a hundred (numba pays ~0.3 us per array argument). The schemas name the
# columns; :class:`Columns` gives Python named views of them.

FLEET_FLOAT = (
    ('k_p', 1),  # leader k_P (1/s)
    ('k_i', 1),  # leader k_I (1/s^2)
    ('fmax_per_kg', 1),  # leader F_max / m (N/kg)
    ('integral', 2),  # PI integral (m)
    ('sense', 5),  # omega_0, omega_0_dot, previous v_0 (x, y), at rest (1.0 / 0.0)
    ('a0', 2),  # measured leader acceleration (m/s^2)
    ('f0d', 2),  # leader force per kg before saturation
    ('f0', 2),  # after saturation
    ('accel', 1),  # shaper: speed rate limit (m/s^2)
    ('ramp', 1),  # shaper: turn ramp (s)
    ('v_shaped', 1),  # shaped mission speed (m/s)
    ('w_shaped', 1),  # shaped turn rate (rad/s)
    ('v_cmd', 1),  # v_0d the PI gets (m/s)
    ('w_cmd', 1),  # omega_0d (rad/s)
    ('psi_cmd', 1),  # psi_0d (rad)
    ('w_from', 1),  # turn-rate blend: from
    ('w_to', 1),  # to
    ('w_t0', 1),  # since (s)
    ('m_t0', 1),  # segment start (s)
    ('m_t1', 1),  # segment end (s)
    ('m_timeout', 1),  # rendezvous timeout (s)
    ('m_turn_to', 1),  # turn to go (rad)
    ('m_psi_start', 1),  # psi_0d at the segment start (rad)
    ('v_t', 1),  # mission target speed (m/s)
    ('w_t', 1),  # mission target turn rate (rad/s)
    ('lad_t0', 1),  # ladder start (s)
    ('lad_len_s', 1),  # ladder duration (s)
    ('size_m', 1),  # L = max slot distance (Eq. 36)
    ('e_formation', 1),  # Eq. 36 on true positions, fraction
    ('e_perceived', 1),  # Eq. 36 as the followers perceive it (received leader state)
    ('omega0', 1),  # the leader's sensed turn rate omega_0, as broadcast (rad/s)
    ('reg_lam', 1),  # the regulator's lambda
    ('restore', 1),  # lambda restore rate (1/s)
    ('lam', 1),  # commanded speed factor
    ('hold_s', 1),  # signal hold (s)
    ('tol', 3),  # in-formation tolerances (m, m/s, hold s)
    ('stall_s', 1),  # rendezvous stall time (s)
    ('resume_s', 1),  # estimates resume after this long unsaturated (s)
    ('resend_s', 1),  # report resend period (s)
    ('expiry_s', 1),  # flag expiry (s)
    ('last_sent', 1),  # oldest of the followers' last sends (s)
    ('route_s', 1),  # route missions: the leader's arc length along the route (m)
    ('route_e', 1),  # its cross-track error (m, > 0 left of the route)
    ('route_look', 1),  # guidance lookahead Delta (m)
    ('route_ramp', 1),  # curvature blend length (m)
    ('m_s1', 1),  # the segment ends at this arc length (m; inf: not on the route)
    ('goal', 3),  # a goto's waypoint (m) and tolerance (m; 0: no goto)
    ('fault_t', 1),  # the next fault's time (s; inf: none left)
    ('omega_tau', 1),  # the leader's omega_0 filter time constant (s; 0: none)
)

FLEET_BOOL = (
    ('active', 1),  # the fleet is running
    ('seg_adapt', 1),  # the segment allows speed adaptation
    ('all_inform', 1),  # every follower in formation (leader's view)
    ('due', 1),  # Mission.advance must run
    ('lad_on', 1),  # a ladder transition is under way
    ('convoy', 1),  # the formation in force is a convoy
    ('adapt', 1),  # speed adaptation on (scenario)
    ('impassable', 1),  # the fleet stopped on impassable terrain
    ('impassable_new', 1),  # ... this step
    ('freeze', 1),  # estimates halt while saturated
    ('rendezvous', 1),  # the segment is a rendezvous
    ('changed', 1),  # a signal or flag changed this step
    ('until_end', 1),  # the run ends with the mission
    ('finished', 1),  # the mission's last phase is over
    ('aborted', 1),  # the mission aborted (rendezvous timeout)
    ('stopped', 1),  # out: the fleet's run ended this step
    ('arrived', 1),  # the leader is within a goto's tolerance of its waypoint
    ('sensed', 1),  # a rover of the fleet has a sensing model (the laws' errors are not true)
    ('extrapolate', 1),  # comms.on_stale = "extrapolate"
    ('wait_expired', 1),  # comms.on_report_expired = "wait"
    ('waiting', 1),  # ... and the leader waits for an expired follower now
    ('waiting_new', 1),  # out: that changed this step (an event)
    ('halt', 1),  # a follower is lost and coordination.on_rover_lost = "stop": the fleet stops
    ('lad_adapt', 1),  # the ladder under way keeps the speed rule on (a close-up, docs/faults.md)
)

FLEET_INT = (
    ('rs', 1),  # first rover (the leader)
    ('re', 1),  # one past the last rover
    ('fs', 1),  # first follower
    ('fe', 1),  # one past the last follower
    ('m_state', 1),  # M_NEW / M_MOVING / M_RENDEZVOUS / M_DONE
    ('dn_seq', 1),  # down-link messages sent (ring index: seq % capacity)
    ('dn_pos', 1),  # next unused down-link draw
    ('up_pos', 1),  # next unused up-link draw
    ('steps', 1),  # steps the fleet runs
    ('route_n', 1),  # pieces of its route (0: not a route mission)
    ('route_i', 1),  # the piece its leader is on
    ('sn_pos', 1),  # next unused sensing draw
)

ROVER_FLOAT = (
    ('tau', 1),  # saturation delay (s)
    ('sat_time', 1),  # drive-limited for (s)
    ('free_time', 1),  # free for (s)
    ('report_speed', 1),  # m/s
    ('speed_prev', 1),  # m/s
    ('lv_speed', 1),  # leader's view of the reported speed (m/s)
    ('latched', 1),  # regulator's per-rover ratio
    ('slot_speed', 1),  # slot mission speed (m/s)
    ('mass', 1),  # kg
)

ROVER_BOOL = (
    ('signal_on', 1),  # saturation signal
    ('lv_sat', 1),  # leader's view of the signal
    ('reg_active', 1),  # regulator: report in use
    ('lost', 1),  # a rover_lost fault: it brakes to rest and is silent (docs/faults.md)
)

FOLLOWER_FLOAT = (
    ('k', 1),  # k_n (1/s^2)
    ('c', 1),  # c_n (1/s)
    ('p', 1),  # p_n (1/s)
    ('slot', 6),  # Q_N, Q_S, their rates and accelerations in force
    ('lad', 4),  # ladder r0, r1, a0, a1
    ('inform_time', 1),  # in tolerance for (s)
    ('lv_time', 1),  # leader: newest report's stamp (s)
    ('last_sent_each', 1),  # s
    ('best_err', 1),  # rendezvous: best |e| (m)
    ('best_time', 1),  # ... when (s)
    ('e', 2),  # e_n (Eq. 32)
    ('e_dot', 2),  # Eq. 33
    ('V', 1),  # V_n (Eq. 54)
    ('V_dot', 1),  # Eq. 59
    ('f_nd', 2),  # f_nd (Eq. 38, N/kg)
    ('unsat_time', 1),  # unsaturated for (s; inf: never saturated)
    ('true_err', 1),  # |e_n| on true positions when it equals the law's (else -1): this step
    ('dn_delay', 1),  # this follower's down-link delay (s)
    ('dn_p', 1),  # ... drop probability
    ('up_delay', 1),  # its up-link delay (s)
    ('up_p', 1),  # ... drop probability
    ('est_max', 4),  # projection bounds per estimate kind (mu_n, mu_0n, beta_n, beta_0n)
    ('est_init', 4),  # the initial estimates per kind (sigma-modification's anchor)
    ('sigma', 1),  # sigma-modification leakage (1/s)
    ('dead_zone', 1),  # dead zone on |e_n| (m)
    ('msg_t', 1),  # when the leader sent the message it holds (s)
    ('burst', 6),  # Gilbert-Elliott: enter, exit, bad-state loss; down-link then up-link
    ('dn_counts', 3),  # down-link messages sent, lost, and loss bursts begun (counters)
    ('jitter', 2),  # random delay: each message waits delay + U jitter (s), down-link, up-link
    ('slope_hat', 2),  # slope estimator: Delta_hat (m/s^2) per axis (docs/slopes.md)
    ('slope_gain', 1),  # its gain gamma (1/s^2)
)

FOLLOWER_BOOL = (
    ('no_estimate', 1),  # the follower does not estimate
    ('inform', 1),  # in-formation flag
    ('lv_inform', 1),  # leader's view of the flag
    ('sent_sat', 1),  # signal last sent
    ('sent_inf', 1),  # flag last sent
    ('stall_reported', 1),
    ('stall_new', 1),  # out: stalled this step
    ('frozen', 1),  # estimates halted this step
    ('estimating', 1),  # estimates integrating
    ('at_rest', 1),  # the follower was at rest when the law ran (its estimates hold)
    ('msg_has', 1),  # a leader message has been delivered to it
    ('msg_conv', 1),  # the delivered message's convoy flag
    ('stale', 1),  # on_stale = extrapolate: its leader state is older than expiry_s (it stops)
    ('stale_new', 1),  # out: that changed this step (an event)
    ('link_bad', 2),  # Gilbert-Elliott state of its down-link, up-link (True: bad)
    ('dn_was_lost', 1),  # its previous down-link message was lost (burst counting)
    ('est_slope', 1),  # it runs the slope estimator (Rover.estimate_slope)
)

FOLLOWER_INT = (
    ('up_head', 1),  # up-link FIFO head
    ('up_len', 1),  # reports in flight
    ('dn_seq', 1),  # the next down-link message it has not yet received (or lost)
    ('path_n', 1),  # convoy path samples it recorded
    ('group', 1),  # first of a group: its size (followers whose down-links are the same and
    # lossless hear the same messages: one law call serves them); 0 for the other members
    ('adapt', 1),  # robust modification (rover_mj.laws.follower.ADAPTATION)
)

# column indices (checked against the schemas at import)
F_K_P = 0
F_K_I = 1
F_FMAX_PER_KG = 2
F_INTEGRAL = 3
F_SENSE = 5
F_A0 = 10
F_F0D = 12
F_F0 = 14
F_ACCEL = 16
F_RAMP = 17
F_V_SHAPED = 18
F_W_SHAPED = 19
F_V_CMD = 20
F_W_CMD = 21
F_PSI_CMD = 22
F_W_FROM = 23
F_W_TO = 24
F_W_T0 = 25
F_M_T0 = 26
F_M_T1 = 27
F_M_TIMEOUT = 28
F_M_TURN_TO = 29
F_M_PSI_START = 30
F_V_T = 31
F_W_T = 32
F_LAD_T0 = 33
F_LAD_LEN_S = 34
F_SIZE_M = 35
F_E_FORMATION = 36
F_E_PERCEIVED = 37
F_OMEGA0 = 38
F_REG_LAM = 39
F_RESTORE = 40
F_LAM = 41
F_HOLD_S = 42
F_TOL = 43
F_STALL_S = 46
F_RESUME_S = 47
F_RESEND_S = 48
F_EXPIRY_S = 49
F_LAST_SENT = 50
F_ROUTE_S = 51
F_ROUTE_E = 52
F_ROUTE_LOOK = 53
F_ROUTE_RAMP = 54
F_M_S1 = 55
F_GOAL = 56
F_FAULT_T = 59
F_OMEGA_TAU = 60
FB_ACTIVE = 0
FB_SEG_ADAPT = 1
FB_ALL_INFORM = 2
FB_DUE = 3
FB_LAD_ON = 4
FB_CONVOY = 5
FB_ADAPT = 6
FB_IMPASSABLE = 7
FB_IMPASSABLE_NEW = 8
FB_FREEZE = 9
FB_RENDEZVOUS = 10
FB_CHANGED = 11
FB_UNTIL_END = 12
FB_FINISHED = 13
FB_ABORTED = 14
FB_STOPPED = 15
FB_ARRIVED = 16
FB_SENSED = 17
FB_EXTRAPOLATE = 18
FB_WAIT_EXPIRED = 19
FB_WAITING = 20
FB_WAITING_NEW = 21
FB_HALT = 22
FB_LAD_ADAPT = 23
FI_RS = 0
FI_RE = 1
FI_FS = 2
FI_FE = 3
FI_M_STATE = 4
FI_DN_SEQ = 5
FI_DN_POS = 6
FI_UP_POS = 7
FI_STEPS = 8
FI_ROUTE_N = 9
FI_ROUTE_I = 10
FI_SN_POS = 11
R_TAU = 0
R_SAT_TIME = 1
R_FREE_TIME = 2
R_REPORT_SPEED = 3
R_SPEED_PREV = 4
R_LV_SPEED = 5
R_LATCHED = 6
R_SLOT_SPEED = 7
R_MASS = 8
RB_SIGNAL_ON = 0
RB_LV_SAT = 1
RB_REG_ACTIVE = 2
RB_LOST = 3
O_K = 0
O_C = 1
O_P = 2
O_SLOT = 3
O_LAD = 9
O_INFORM_TIME = 13
O_LV_TIME = 14
O_LAST_SENT_EACH = 15
O_BEST_ERR = 16
O_BEST_TIME = 17
O_E = 18
O_E_DOT = 20
O_V = 22
O_V_DOT = 23
O_F_ND = 24
O_UNSAT_TIME = 26
O_TRUE_ERR = 27
O_DN_DELAY = 28
O_DN_P = 29
O_UP_DELAY = 30
O_UP_P = 31
O_EST_MAX = 32
O_EST_INIT = 36
O_SIGMA = 40
O_DEAD_ZONE = 41
O_MSG_T = 42
O_BURST = 43
O_DN_COUNTS = 49
O_JITTER = 52
O_SLOPE_HAT = 54
O_SLOPE_GAIN = 56
OB_NO_ESTIMATE = 0
OB_INFORM = 1
OB_LV_INFORM = 2
OB_SENT_SAT = 3
OB_SENT_INF = 4
OB_STALL_REPORTED = 5
OB_STALL_NEW = 6
OB_FROZEN = 7
OB_ESTIMATING = 8
OB_AT_REST = 9
OB_MSG_HAS = 10
OB_MSG_CONV = 11
OB_STALE = 12
OB_STALE_NEW = 13
OB_LINK_BAD = 14
OB_DN_WAS_LOST = 16
OB_EST_SLOPE = 17
OI_UP_HEAD = 0
OI_UP_LEN = 1
OI_DN_SEQ = 2
OI_PATH_N = 3
OI_GROUP = 4
OI_ADAPT = 5


def _check_columns() -> None:
    """The index constants agree with the schemas (no overlap, no gap)."""
    g = globals()
    for prefix, schema in (("F", FLEET_FLOAT), ("FB", FLEET_BOOL), ("FI", FLEET_INT),
                           ("R", ROVER_FLOAT), ("RB", ROVER_BOOL), ("O", FOLLOWER_FLOAT),
                           ("OB", FOLLOWER_BOOL), ("OI", FOLLOWER_INT)):
        off = 0
        for name, width in schema:
            assert g[f"{prefix}_{name.upper()}"] == off, (prefix, name)
            off += width


_check_columns()


def _width(schema: tuple) -> int:
    return sum(w for _, w in schema)


class Columns:
    """Named views (``.lam``, ``.slot``, ...) of the columns of packed state arrays."""

    def __getattr__(self, name: str) -> np.ndarray:  # (for type checkers: the views are set
        raise AttributeError(name)  # in __init__, so this runs only for a name not in a schema)

    def __init__(self, *packed: tuple[np.ndarray, tuple]) -> None:
        for array, schema in packed:
            off = 0
            for name, width in schema:
                setattr(self, name, array[:, off] if width == 1 else array[:, off:off + width])
                off += width


@njit_inline
def _pre(t: float, FF: np.ndarray, FB: np.ndarray, FI: np.ndarray, RF: np.ndarray,
         RB: np.ndarray, OF: np.ndarray, OB: np.ndarray, OI: np.ndarray,
         up_buf: np.ndarray) -> bool:
    """Before the mission step: the leader receives reports, drops stale flags and sees its
    own signal; the due test of each fleet's mission. Returns whether any fleet is due."""
    any_due = False
    cap = up_buf.shape[1]
    for k in range(FF.shape[0]):
        if not FB[k, FB_ACTIVE]:
            FB[k, FB_DUE] = False  # a fleet that has stopped never advances its mission again
            continue
        r0, a, b = FI[k, FI_RS], FI[k, FI_FS], FI[k, FI_FE]
        for f in range(a, b):
            r = r0 + 1 + f - a
            if OF[f, O_JITTER + 1] > 0.0:  # reports may overtake one another: the newest wins
                _receive_jittered(t, up_buf[f], OI[f:f + 1], OF[f:f + 1], OB[f:f + 1],
                                  RB[r:r + 1], RF[r:r + 1])
                continue
            # leader: the followers' flags as received (a FIFO per follower)
            while OI[f, OI_UP_LEN] > 0 and up_buf[f, OI[f, OI_UP_HEAD], 0] <= t + 1e-12:
                row = up_buf[f, OI[f, OI_UP_HEAD]]
                OF[f, O_LV_TIME] = row[1]
                RB[r, RB_LV_SAT] = row[2] != 0.0
                RF[r, R_LV_SPEED] = row[3]
                OB[f, OB_LV_INFORM] = row[4] != 0.0
                OI[f, OI_UP_HEAD] = (OI[f, OI_UP_HEAD] + 1) % cap
                OI[f, OI_UP_LEN] -= 1
        for f in range(a, b):
            if t - OF[f, O_LV_TIME] > FF[k, F_EXPIRY_S]:  # an old flag expires
                RB[r0 + 1 + f - a, RB_LV_SAT] = False
                OB[f, OB_LV_INFORM] = False
            if RB[r0 + 1 + f - a, RB_LOST]:  # a lost follower: its reports are ignored, and
                RB[r0 + 1 + f - a, RB_LV_SAT] = False  # nobody waits for it
                OB[f, OB_LV_INFORM] = True
        # the leader's own signal is local (Sec. VI.B)
        RB[r0, RB_LV_SAT], RF[r0, R_LV_SPEED] = RB[r0, RB_SIGNAL_ON], RF[r0, R_REPORT_SPEED]
        every = True
        for f in range(a, b):
            every = every and OB[f, OB_LV_INFORM]
        FB[k, FB_ALL_INFORM] = every
        # the conditions under which Mission.advance changes anything
        st = FI[k, FI_M_STATE]
        if st == M_NEW:
            due = True
        elif st == M_RENDEZVOUS:
            due = every or t - FF[k, F_M_T0] >= FF[k, F_M_TIMEOUT]
        elif st == M_MOVING:
            turned = abs(FF[k, F_PSI_CMD] - FF[k, F_M_PSI_START])
            due = (t >= FF[k, F_M_T1] or turned + abs(FF[k, F_W_CMD]) * FF[k, F_RAMP] / 2.0
                   >= FF[k, F_M_TURN_TO] or FF[k, F_ROUTE_S] >= FF[k, F_M_S1]
                   or (FB[k, FB_ARRIVED] and FF[k, F_GOAL + 2] > 0.0))
        else:
            due = False
        due = due or t + 1e-12 >= FF[k, F_FAULT_T]  # a fault is due (Python applies it)
        FB[k, FB_DUE] = due
        any_due = any_due or due
    return any_due


@njit_inline
def _post(t: float, dt: float, g: float, S: tuple, C: tuple, P: tuple,
          xy: np.ndarray, v: np.ndarray, xy_true: np.ndarray, heading: np.ndarray,
          yaw_rate: np.ndarray, mu: np.ndarray, beta: np.ndarray, f_desired: np.ndarray,
          work: np.ndarray, grades: tuple) -> int:
    """After the mission step: slots, regulator, shaper, leader PI, down-link, follower law.

    ``S``, ``C``, ``P``: the loop's state, channel and path tuples, as :func:`_run` takes them
    (one tuple each rather than their ~30 arrays: a call with more than 30 arguments cannot
    be inlined).
    ``xy``, ``v``: the rovers' sensed positions and velocities (rover_mj.sensing: what the
    laws see; the truth itself without a sensing model); ``xy_true``: the truth (the formation
    error of Eq. 36 is measured on it).

    Writes every active fleet's desired forces into ``f_desired`` (N, 2); ``work``
    (8, max F + 2, 2) is scratch space (q, q_dot, q_ddot, heading vectors, convoy path points,
    their heading and curvature, twice: the followers' and the true error's). Returns
    POST_IMPASSABLE if a fleet became impassable, | POST_PATH_FULL if a convoy path buffer
    must grow before the next step. ``grades`` = (graded (1,) bool, grade (N, 2), cos_t (N,),
    mu_eff (N,), beta_eff (N,)): on a map with elevation, the ground's grade under each rover
    (rover_mj.elevation.grade_kernel) and scratch for the friction under the normal load.
    """
    FF, FB, FI, RF, RB, OF, OB, OI, theta, rates = S
    (dn_arr, dn_lead, dn_conv, dn_slot, dn_lost, msg_lead, msg_slot, dn_rand, _up_buf, _up_rand, blackouts,
     msg_ext, dn_jit) = C
    path_xy, path_psi, path_s, route_pc = P
    status = 0
    graded, grade, cos_t, mu_eff, beta_eff = grades[0], grades[1], grades[2], grades[3], grades[4]
    if graded[0]:  # the effective friction mu cos(theta), beta cos(theta): V's truth (Eq. 54)
        for i in range(mu.shape[0]):
            mu_eff[i], beta_eff[i] = mu[i] * cos_t[i], beta[i] * cos_t[i]
        mu, beta = mu_eff, beta_eff
    cap = dn_arr.shape[1]
    for k in range(FF.shape[0]):
        if not FB[k, FB_ACTIVE]:
            continue
        r0, re, a, b = FI[k, FI_RS], FI[k, FI_RE], FI[k, FI_FS], FI[k, FI_FE]
        nf = b - a
        slot = OF[a:b, O_SLOT:O_SLOT + 6]
        if FB[k, FB_LAD_ON]:  # a ladder moves the slots (Sec. VII)
            ladder_slots(t, FF[k, F_LAD_T0], FF[k, F_LAD_LEN_S], OF[a:b, O_LAD:O_LAD + 4], slot)
            if t >= FF[k, F_LAD_T0] + FF[k, F_LAD_LEN_S]:
                FB[k, FB_LAD_ON] = False
                slot[:, 2:6] = 0.0
        v_t, w_t = FF[k, F_V_T], FF[k, F_W_T]
        on_route = FI[k, FI_ROUTE_N] > 0
        kap = 0.0
        if on_route:  # the leader's reference on its route (rover_mj.route)
            i, s_ref, e_ct, psi_ff, kap = route_reference(
                route_pc[k], FI[k, FI_ROUTE_N], FI[k, FI_ROUTE_I], FF[k, F_ROUTE_S], xy[r0, 0],
                xy[r0, 1], FF[k, F_ROUTE_RAMP])
            FI[k, FI_ROUTE_I], FF[k, F_ROUTE_S], FF[k, F_ROUTE_E] = i, s_ref, e_ct
            w_t = v_t * kap  # omega_0d = v_0d kappa: the route's turn rate at the mission speed
            FF[k, F_W_T] = w_t
            FB[k, FB_ARRIVED] = (FF[k, F_GOAL + 2] > 0.0 and norm2(
                xy[r0, 0] - FF[k, F_GOAL], xy[r0, 1] - FF[k, F_GOAL + 1]) <= FF[k, F_GOAL + 2])
        # speed regulator (Eqs. 68-71): lambda from the most limiting report
        st = FI[k, FI_M_STATE]
        enabled = (FB[k, FB_ADAPT] and (st == M_MOVING or st == M_RENDEZVOUS)
                   and FB[k, FB_SEG_ADAPT] and (not FB[k, FB_LAD_ON] or FB[k, FB_LAD_ADAPT]))
        RF[r0, R_SLOT_SPEED] = v_t
        for f in range(nf):  # |v_nd| per slot (coordination.slot_mission_speed)
            RF[r0 + 1 + f, R_SLOT_SPEED] = norm2(v_t + w_t * slot[f, 0], w_t * slot[f, 1])
        lam_reg = regulator_kernel(RB[r0:re, RB_LV_SAT], RF[r0:re, R_LV_SPEED],
                                   RF[r0:re, R_SLOT_SPEED], MIN_SLOT_SPEED_M_S,
                                   RF[r0:re, R_LATCHED], RB[r0:re, RB_REG_ACTIVE],
                                   FF[k, F_REG_LAM], FF[k, F_RESTORE], dt, enabled)
        FF[k, F_REG_LAM] = lam_reg
        if enabled and not FB[k, FB_IMPASSABLE]:
            any_active = False
            lo = np.inf
            for i in range(r0, re):
                any_active = any_active or RB[i, RB_REG_ACTIVE]
                lo = min(lo, RF[i, R_LATCHED])
            if any_active and lo < IMPASSABLE_LAMBDA:
                FB[k, FB_IMPASSABLE] = True
                FB[k, FB_IMPASSABLE_NEW] = True
                status |= POST_IMPASSABLE
        if FB[k, FB_IMPASSABLE] or FB[k, FB_HALT]:  # (halt: a rover lost, on_rover_lost = stop)
            lam_reg = 0.0
        if FB[k, FB_WAIT_EXPIRED]:  # a follower heard before, silent for expiry_s: wait
            waiting = False
            for f in range(a, b):
                last = OF[f, O_LV_TIME]
                waiting = waiting or (last > -np.inf and t - last > FF[k, F_EXPIRY_S]
                                      and not RB[r0 + 1 + f - a, RB_LOST])
            if waiting != FB[k, FB_WAITING]:
                FB[k, FB_WAITING], FB[k, FB_WAITING_NEW] = waiting, True
                status |= POST_STALE
            if waiting:
                lam_reg = 0.0
        if lam_reg < FF[k, F_LAM]:
            FF[k, F_LAM] = max(lam_reg, FF[k, F_LAM] - LAMBDA_DROP_PER_S * dt)
        else:
            FF[k, F_LAM] = lam_reg
        # command shaper: speed rate-limited, turn rate blended by a smoothstep
        acc = FF[k, F_ACCEL]
        dv = v_t - FF[k, F_V_SHAPED]
        FF[k, F_V_SHAPED] += max(-acc * dt, min(acc * dt, dv))
        lam = FF[k, F_LAM]
        if on_route:  # the route gives the heading; the speed rule scales the speed only
            FF[k, F_V_CMD] = lam * FF[k, F_V_SHAPED]  # v_bar_0d = lambda v_0d   (Eqs. 69, 71)
            FF[k, F_W_CMD] = FF[k, F_V_CMD] * kap  # omega_bar_0d = v_bar_0d kappa (radius kept)
            # line-of-sight guidance: psi_0d = psi_route - atan(e / Delta)   (docs/routes.md)
            FF[k, F_PSI_CMD] = psi_ff - math.atan(FF[k, F_ROUTE_E] / FF[k, F_ROUTE_LOOK])
        else:
            if w_t != FF[k, F_W_TO]:
                FF[k, F_W_FROM], FF[k, F_W_TO], FF[k, F_W_T0] = FF[k, F_W_SHAPED], w_t, t
            ramp = FF[k, F_RAMP]
            x = 1.0 if ramp <= 0 else min(1.0, max(0.0, (t - FF[k, F_W_T0]) / ramp))
            w_from = FF[k, F_W_FROM]
            FF[k, F_W_SHAPED] = w_from + (FF[k, F_W_TO] - w_from) * x * x * (3.0 - 2.0 * x)
            FF[k, F_V_CMD] = lam * FF[k, F_V_SHAPED]  # v_bar_0d = lambda v_0d   (Eqs. 69, 71)
            FF[k, F_W_CMD] = lam * FF[k, F_W_SHAPED]  # omega_bar_0d = lambda omega_0d (Eq. 70)
            FF[k, F_PSI_CMD] += FF[k, F_W_CMD] * dt  # psi_0d = psi_0d^pre + int omega_0d dt (28)
        # leader: PI on velocity (Eqs. 26-29), saturation (Eq. 30), own turn rate
        sense = FF[k, F_SENSE:F_SENSE + 5]
        f0d, f0, a0 = (FF[k:k + 1, F_F0D:F_F0D + 2], FF[k:k + 1, F_F0:F_F0 + 2],
                       FF[k:k + 1, F_A0:F_A0 + 2])
        leader_kernel(FF[k, F_V_CMD], FF[k, F_W_CMD], FF[k, F_PSI_CMD], v[r0:r0 + 1], heading[r0],
                       FF[k:k + 1, F_INTEGRAL:F_INTEGRAL + 2], FF[k, F_K_P:F_K_P + 1],
                       FF[k, F_K_I:F_K_I + 1], FF[k, F_FMAX_PER_KG:F_FMAX_PER_KG + 1], dt, sense,
                       f0d, f0, a0, yaw_rate[r0], FF[k, F_OMEGA_TAU])
        for j in range(2):
            f_desired[r0, j] = f0d[0, j] * RF[r0, R_MASS]
        FF[k, F_OMEGA0] = sense[0]
        if nf == 0:
            continue  # nobody to tell
        # down-link: the leader broadcasts its state and the slots in force into a ring per
        # fleet; each follower receives it after its own delay, or loses it (its own draw)
        seq = FI[k, FI_DN_SEQ]
        i = seq % cap
        dn_arr[k, i] = t  # sent at
        _pack(dn_lead[k, i], xy[r0], v[r0], f0[0], heading[r0], sense, a0[0])
        _copy2(dn_slot[a:b, i], slot)
        dn_conv[k, i] = FB[k, FB_CONVOY]
        for o in range(a, b):
            lost = False
            if OF[o, O_DN_P] > 0.0:
                lost = dn_rand[k, FI[k, FI_DN_POS]] < OF[o, O_DN_P]
                FI[k, FI_DN_POS] += 1
            if OF[o, O_BURST] > 0.0:  # a Gilbert-Elliott down-link (its own draws, after)
                lost = _burst(dn_rand[k], FI[k:k + 1, FI_DN_POS], OF[o, O_BURST:O_BURST + 3],
                              OB[o:o + 1, OB_LINK_BAD], lost)
            lost = lost or _in_window(blackouts[o, 0], t)
            dn_lost[o, i] = lost
            if OF[o, O_JITTER] > 0.0:  # its own random delay (a draw after the loss draws)
                dn_jit[o, i] = dn_rand[k, FI[k, FI_DN_POS]] * OF[o, O_JITTER]
                FI[k, FI_DN_POS] += 1
            c = OF[o, O_DN_COUNTS:O_DN_COUNTS + 3]
            c[0] += 1.0
            if lost:
                c[1] += 1.0
                if not OB[o, OB_DN_WAS_LOST]:
                    c[2] += 1.0
            OB[o, OB_DN_WAS_LOST] = lost
        FI[k, FI_DN_SEQ] = seq + 1
        # followers see only their last delivered message; a group of followers with the
        # same lossless down-link hears the same messages, so one law call serves it
        total, heard = 0.0, False
        f = 0
        while f < nf:
            o, r, gs = a + f, r0 + 1 + f, OI[a + f, OI_GROUP]
            fresh = False
            if OF[o, O_JITTER] > 0.0:  # (a group of one: jittered links are never grouped)
                fresh = _deliver_jittered(t, seq, dn_arr[k], dn_lead[k], dn_conv[k], dn_slot[o],
                                          dn_lost[o], dn_jit[o], OF[o:o + 1], OB[o:o + 1],
                                          OI[o:o + 1], msg_lead[o], msg_slot[o])
            while (OF[o, O_JITTER] == 0.0 and OI[o, OI_DN_SEQ] <= seq
                   and dn_arr[k, OI[o, OI_DN_SEQ] % cap] + OF[o, O_DN_DELAY] <= t + 1e-12):
                j = OI[o, OI_DN_SEQ] % cap
                if not dn_lost[o, j]:
                    _copy1(msg_lead[o], dn_lead[k, j])
                    for u in range(o, o + gs):
                        _copy1(msg_slot[u], dn_slot[u, j])
                        OF[u, O_MSG_T] = dn_arr[k, j]
                    OB[o, OB_MSG_CONV] = dn_conv[k, j]
                    OB[o, OB_MSG_HAS] = True
                    fresh = OI[o, OI_DN_SEQ] == seq  # this step's: the true state
                OI[o, OI_DN_SEQ] += 1
            if seq + 1 - OI[o, OI_DN_SEQ] >= cap:
                raise RuntimeError("down-link ring full")
            for u in range(o + 1, o + gs):
                OB[u, OB_MSG_HAS], OB[u, OB_MSG_CONV] = OB[o, OB_MSG_HAS], OB[o, OB_MSG_CONV]
            if not OB[o, OB_MSG_HAS]:
                f_desired[r:r + gs] = 0.0  # nothing received yet (delay, loss): they wait
                for u in range(o, o + gs):
                    OF[u, O_TRUE_ERR] = -1.0  # (measured on true positions below)
                    if RB[r + u - o, RB_LOST]:  # (a lost one brakes, f_nd = -c_n v_n)
                        for j in range(2):
                            f_desired[r + u - o, j] = (-OF[u, O_C] * v[r + u - o, j]
                                                       * RF[r + u - o, R_MASS])
                f += gs
                continue
            m = msg_lead[o:o + 1]
            if FB[k, FB_EXTRAPOLATE]:  # comms.on_stale = "extrapolate"
                age = t - OF[o, O_MSG_T]
                stale = age > FF[k, F_EXPIRY_S]
                if stale != OB[o, OB_STALE]:
                    for u in range(o, o + gs):
                        OB[u, OB_STALE], OB[u, OB_STALE_NEW] = stale, True
                    status |= POST_STALE
                if stale:  # too old: brake to a stop in place, f_nd = -c_n v_n (no law runs)
                    for u in range(gs):
                        OF[o + u, O_TRUE_ERR] = -1.0
                        for j in range(2):
                            f_desired[r + u, j] = -OF[o + u, O_C] * v[r + u, j] * RF[r + u, R_MASS]
                    f += gs
                    continue
                if age > 0.0:  # the leader's state extrapolated from its send time to now
                    _copy1(msg_ext[0], msg_lead[o])
                    e0 = msg_ext[0]
                    for j in range(2):
                        e0[j] += e0[2 + j] * age + 0.5 * e0[9 + j] * age * age
                        e0[2 + j] += e0[9 + j] * age
                    e0[6] += e0[7] * age + 0.5 * e0[8] * age * age
                    e0[7] += e0[8] * age
                    m = msg_ext[0:1]
            m_r0, m_v0, m_f0 = m[:, 0:2], m[:, 2:4], m[:, 4:6]
            m_psi, m_w, m_wd, m_a0 = m[:, 6], m[:, 7], m[:, 8], m[:, 9:11]
            ms = msg_slot[o:o + gs]
            q, q_d, q_dd = work[0, :gs], work[1, :gs], work[2, :gs]
            if not OB[o, OB_MSG_CONV]:
                slot_q_into(ms[:, 0], ms[:, 1], ms[:, 2], ms[:, 3], ms[:, 4], ms[:, 5], m_psi,
                            m_w, m_wd, q, q_d, q_dd)
            else:
                psi_path = travel_heading(m[0, 2], m[0, 3], m[0, 6])
                n = path_add(path_xy[o], path_psi[o], path_s[o], OI[o, OI_PATH_N], m[0, 0],
                             m[0, 1], psi_path, 0.01)
                OI[o, OI_PATH_N] = n
                if n >= path_s.shape[1] - 1:
                    status |= POST_PATH_FULL
                convoy_into(path_s[o, :n], path_xy[o, :n], path_psi[o, :n], m_r0, m_v0, m_a0,
                            psi_path, ms[:, 1], q, q_d, q_dd, work[4, :gs], work[5, :gs])
            ge = o + gs
            f_nd = OF[o:ge, O_F_ND:O_F_ND + 2]
            # (|e_n| goes into the true-error column: the same number on a fresh message)
            follower_kernel(m_r0, m_v0, m_f0, m_psi, m[0, 11] != 0.0, m_a0, q, q_d, q_dd,
                            xy[r:r + gs], v[r:r + gs], heading[r:r + gs], theta[o:ge],
                            OF[o:ge, O_K], OF[o:ge, O_C], OF[o:ge, O_P], g, mu[r:r + gs],
                            mu[r0:r0 + 1], beta[r:r + gs], beta[r0:r0 + 1], f_nd,
                            OF[o:ge, O_E:O_E + 2], OF[o:ge, O_E_DOT:O_E_DOT + 2], OF[o:ge, O_V],
                            OF[o:ge, O_V_DOT], rates[o:ge], OF[o:ge, O_TRUE_ERR], work[3])
            heard = True
            same = (fresh and OB[o, OB_MSG_CONV] == FB[k, FB_CONVOY]
                    and not FB[k, FB_SENSED] and not FB[k, FB_EXTRAPOLATE])
            for u in range(gs):  # each follower's error, in follower order (Eq. 36)
                OB[o + u, OB_AT_REST] = norm2(v[r + u, 0], v[r + u, 1]) <= REST_SPEED_M_S
                if RB[r + u, RB_LOST]:  # lost: out of the formation, brakes, f_nd = -c_n v_n
                    for j in range(2):
                        f_desired[r + u, j] = -OF[o + u, O_C] * v[r + u, j] * RF[r + u, R_MASS]
                    continue
                if OB[o + u, OB_EST_SLOPE]:
                    _slope_term(OF[o + u], f_nd[u], g, grade[r0], grade[r + u])
                total += OF[o + u, O_TRUE_ERR]
                if not same:  # not this step's true state and formation: measured below
                    OF[o + u, O_TRUE_ERR] = -1.0
                for j in range(2):
                    f_desired[r + u, j] = f_nd[u, j] * RF[r + u, R_MASS]
            f += gs
        if heard:
            FF[k, F_E_PERCEIVED] = total / FF[k, F_SIZE_M]  # Eq. 36 on the received states
        # Eq. 36 on true positions, every follower, heard or not: the slots in force at the
        # leader's true heading, a convoy's along the path the follower recorded (rigid
        # slots, i.e. straight behind the leader, while it has no convoy path yet)
        total_true = 0.0
        for f in range(nf):
            o, r = a + f, r0 + 1 + f
            if RB[r, RB_LOST]:  # no longer part of the formation
                continue
            if OF[o, O_TRUE_ERR] >= 0.0:
                total_true += OF[o, O_TRUE_ERR]
                continue
            h = o
            while OI[h, OI_GROUP] == 0:  # the group's head keeps the path
                h -= 1
            on_path = FB[k, FB_CONVOY] and OB[h, OB_MSG_CONV]
            n = OI[h, OI_PATH_N] if on_path else 0
            total_true += true_error_sum(
                xy_true[r0], heading[r0], xy_true[r:r + 1], slot[f:f + 1, 0], slot[f:f + 1, 1],
                on_path,
                path_s[h, :n], path_xy[h, :n], path_psi[h, :n], work[6, :1], work[7, :1])
        FF[k, F_E_FORMATION] = total_true / FF[k, F_SIZE_M]
    return status


@njit_hot
def _slope_term(of: np.ndarray, f_nd: np.ndarray, g: float, grade0: np.ndarray,
                grade_n: np.ndarray) -> None:
    """The slope estimator's part of a follower's step (docs/slopes.md): its estimate joins
    the law, and V_n (Eq. 54) gains its term, with the true Delta = g (grade_0 - grade_n)."""
    for j in range(2):
        f_nd[j] += of[O_SLOPE_HAT + j]  # f_nd = (Eq. 38) + Delta_hat   (Eq. S2)
        miss = g * (grade0[j] - grade_n[j]) - of[O_SLOPE_HAT + j]  # Delta_tilde
        of[O_V] += 0.5 * miss * miss / of[O_SLOPE_GAIN]  # V_n += |Delta_tilde|^2 / (2 gamma) (S3)


@njit_hot
def _deliver_jittered(t: float, seq: int, arr: np.ndarray, lead: np.ndarray, conv: np.ndarray,
                      slot: np.ndarray, lost: np.ndarray, jit: np.ndarray, OF1: np.ndarray,
                      OB1: np.ndarray, OI1: np.ndarray, msg_lead: np.ndarray,
                      msg_slot: np.ndarray) -> bool:
    """A jittered down-link (one follower, rows ``OF1``, ``OB1``, ``OI1`` of it): of the
    messages in flight, from the oldest it has not received to ``seq`` (this step's), the
    newest that has arrived (sent + delay + its own jitter <= t) and is not lost becomes the
    held message; older ones still in flight are then never used (a receiver keeps the
    newest it has). Returns whether it is this step's message."""
    cap = arr.shape[0]
    j0 = OI1[0, OI_DN_SEQ]
    got = -1
    q = seq
    while q >= j0:
        jj = q % cap
        if not lost[jj] and arr[jj] + OF1[0, O_DN_DELAY] + jit[jj] <= t + 1e-12:
            got = q
            break
        q -= 1
    nxt = j0
    if got >= 0:  # (every message from j0 on is newer than the one held)
        jj = got % cap
        _copy1(msg_lead, lead[jj])
        _copy1(msg_slot, slot[jj])
        OF1[0, O_MSG_T] = arr[jj]
        OB1[0, OB_MSG_CONV] = conv[jj]
        OB1[0, OB_MSG_HAS] = True
        nxt = got + 1
    while nxt <= seq and lost[nxt % cap]:
        nxt += 1
    OI1[0, OI_DN_SEQ] = nxt
    return got == seq


@njit_hot
def _receive_jittered(t: float, buf: np.ndarray, OI1: np.ndarray, OF1: np.ndarray,
                      OB1: np.ndarray, RB1: np.ndarray, RF1: np.ndarray) -> None:
    """A jittered up-link (one follower's FIFO ``buf``, in send order, arrivals in any
    order): every report that has arrived leaves the FIFO, and the leader takes it if it is
    newer than the one it holds (the newest wins); the others keep their order."""
    cap = buf.shape[0]
    h, n = OI1[0, OI_UP_HEAD], OI1[0, OI_UP_LEN]
    keep = 0
    for q in range(n):
        src = (h + q) % cap
        if buf[src, 0] <= t + 1e-12:
            if buf[src, 1] > OF1[0, O_LV_TIME]:
                OF1[0, O_LV_TIME] = buf[src, 1]
                RB1[0, RB_LV_SAT] = buf[src, 2] != 0.0
                RF1[0, R_LV_SPEED] = buf[src, 3]
                OB1[0, OB_LV_INFORM] = buf[src, 4] != 0.0
        else:
            if keep != q:
                dst = (h + keep) % cap
                for c in range(buf.shape[1]):
                    buf[dst, c] = buf[src, c]
            keep += 1
    OI1[0, OI_UP_LEN] = keep


@njit_hot
def _burst(rand: np.ndarray, pos: np.ndarray, p: np.ndarray, bad: np.ndarray,
           lost_good: bool) -> bool:
    """One message on a Gilbert-Elliott link: the state moves (good -> bad with p[0], bad ->
    good with p[1], one draw), then a message in the bad state is lost with p[2] (a second
    draw unless p[2] = 1); in the good state the link's own loss ``lost_good`` stands."""
    u = rand[pos[0]]
    pos[0] += 1
    bad[0] = (u >= p[1]) if bad[0] else (u < p[0])
    if not bad[0]:
        return lost_good
    if p[2] >= 1.0:
        return True
    u = rand[pos[0]]
    pos[0] += 1
    return u < p[2]


@njit_hot
def _in_window(windows: np.ndarray, t: float) -> bool:
    """Whether t lies in one of a link's blackout windows (W, 2) [start, end) (inf-padded)."""
    for w in range(windows.shape[0]):
        if windows[w, 0] <= t < windows[w, 1]:
            return True
    return False


@njit_hot
def _copy1(dst: np.ndarray, src: np.ndarray) -> None:
    """dst[:] = src, 1-D (a loop: array assignment needs numba's runtime)."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@njit_hot
def _copy2(dst: np.ndarray, src: np.ndarray) -> None:
    """dst[:] = src, 2-D."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = src[i, j]


@njit_hot
def _pack(row: np.ndarray, r0: np.ndarray, v0: np.ndarray, f0: np.ndarray, psi0: float,
          sense: np.ndarray, a0: np.ndarray) -> None:
    """One leader message row (MSG_COLS)."""
    row[0], row[1], row[2], row[3], row[4], row[5] = r0[0], r0[1], v0[0], v0[1], f0[0], f0[1]
    row[6], row[7], row[8], row[9], row[10] = psi0, sense[0], sense[1], a0[0], a0[1]
    row[11] = sense[4]


@njit_inline
def _after(step: int, t: float, dt: float, FF: np.ndarray, FB: np.ndarray, FI: np.ndarray,
           RF: np.ndarray, RB: np.ndarray, OF: np.ndarray, OB: np.ndarray, OI: np.ndarray,
           theta: np.ndarray, rates: np.ndarray, up_buf: np.ndarray, up_rand: np.ndarray,
           blackouts: np.ndarray, sat: np.ndarray, f_applied: np.ndarray, heading: np.ndarray,
           speed: np.ndarray) -> int:
    """After the physics: signals and flags, stall watch, reports, estimators; the fleets
    whose run ends after this step (``step``, counted from 0) stop (``stopped``).

    Returns AFTER_NEWS if a fleet has a signal or flag change or a stall to report,
    | AFTER_STOPPED if a fleet stopped.
    """
    news = False
    stopped = False
    cap = up_buf.shape[1]
    for k in range(FF.shape[0]):
        if not FB[k, FB_ACTIVE]:
            FB[k, FB_CHANGED] = False
            continue
        r0, re, a, b = FI[k, FI_RS], FI[k, FI_RE], FI[k, FI_FS], FI[k, FI_FE]
        changed = flags_kernel(sat[r0:re], f_applied[r0:re], heading[r0:re], speed[r0:re],
                               RF[r0:re, R_SPEED_PREV], OF[a:b, O_E:O_E + 2],
                               OF[a:b, O_E_DOT:O_E_DOT + 2], FF[k, F_V_CMD], RF[r0:re, R_TAU],
                               FF[k, F_HOLD_S], dt, RF[r0:re, R_SAT_TIME],
                               RF[r0:re, R_FREE_TIME], RB[r0:re, RB_SIGNAL_ON],
                               RF[r0:re, R_REPORT_SPEED], FF[k, F_TOL], FF[k, F_TOL + 1],
                               FF[k, F_TOL + 2], OF[a:b, O_INFORM_TIME], OB[a:b, OB_INFORM])
        for f in range(a, b):  # a follower that has heard nothing has no error to be small
            if not OB[f, OB_MSG_HAS]:
                OB[f, OB_INFORM] = False
                OF[f, O_INFORM_TIME] = 0.0
        FB[k, FB_CHANGED] = changed
        news = news or changed
        if b == a:
            continue
        if FB[k, FB_RENDEZVOUS]:  # Simulation._stall
            for f in range(a, b):
                if RB[r0 + 1 + f - a, RB_LOST]:
                    continue
                err = norm2(OF[f, O_E], OF[f, O_E + 1])
                if err < 0.99 * OF[f, O_BEST_ERR]:
                    OF[f, O_BEST_ERR], OF[f, O_BEST_TIME] = err, t
                if (not OB[f, OB_INFORM] and t - OF[f, O_BEST_TIME] >= FF[k, F_STALL_S]
                        and not OB[f, OB_STALL_REPORTED]):
                    OB[f, OB_STALL_REPORTED] = True
                    OB[f, OB_STALL_NEW] = True
                    news = True
        resend = FF[k, F_RESEND_S]
        if changed or t - FF[k, F_LAST_SENT] >= resend - 1e-12:
            # a flag changed (event-triggered) or the periodic resend is due
            oldest = np.inf
            for f in range(a, b):
                r = r0 + 1 + f - a
                if RB[r, RB_LOST]:
                    continue  # silent
                due = t - OF[f, O_LAST_SENT_EACH] >= resend - 1e-12
                if changed:
                    due = (due or RB[r, RB_SIGNAL_ON] != OB[f, OB_SENT_SAT]
                           or OB[f, OB_INFORM] != OB[f, OB_SENT_INF])
                if due:
                    keep = True
                    if OF[f, O_UP_P] > 0.0:
                        keep = up_rand[k, FI[k, FI_UP_POS]] >= OF[f, O_UP_P]
                        FI[k, FI_UP_POS] += 1
                    if OF[f, O_BURST + 3] > 0.0:  # a Gilbert-Elliott up-link
                        keep = not _burst(up_rand[k], FI[k:k + 1, FI_UP_POS],
                                          OF[f, O_BURST + 3:O_BURST + 6],
                                          OB[f:f + 1, OB_LINK_BAD + 1], not keep)
                    keep = keep and not _in_window(blackouts[f, 1], t)
                    if keep:
                        if OI[f, OI_UP_LEN] == cap:
                            raise RuntimeError("up-link FIFO full")
                        row = up_buf[f, (OI[f, OI_UP_HEAD] + OI[f, OI_UP_LEN]) % cap]
                        row[0], row[1] = t + OF[f, O_UP_DELAY], t
                        if OF[f, O_JITTER + 1] > 0.0:  # its own random delay
                            row[0] += up_rand[k, FI[k, FI_UP_POS]] * OF[f, O_JITTER + 1]
                            FI[k, FI_UP_POS] += 1
                        row[2] = 1.0 if RB[r, RB_SIGNAL_ON] else 0.0
                        row[3] = RF[r, R_REPORT_SPEED]
                        row[4] = 1.0 if OB[f, OB_INFORM] else 0.0
                        OI[f, OI_UP_LEN] += 1
                    OF[f, O_LAST_SENT_EACH] = t
                    OB[f, OB_SENT_SAT] = RB[r, RB_SIGNAL_ON]
                    OB[f, OB_SENT_INF] = OB[f, OB_INFORM]
                oldest = min(oldest, OF[f, O_LAST_SENT_EACH])
            FF[k, F_LAST_SENT] = oldest
        for f in range(a, b):  # halted while saturated (Sec. VI.A) and at rest
            if not OB[f, OB_MSG_HAS]:
                OB[f, OB_FROZEN] = True  # nothing received yet: no law ran, nothing to learn
                continue
            if sat[r0 + 1 + f - a]:
                OF[f, O_UNSAT_TIME] = 0.0
            else:
                OF[f, O_UNSAT_TIME] += dt
            # resumed only after estimate_resume_s unsaturated (0: the paper's rule)
            held = sat[r0 + 1 + f - a] or OF[f, O_UNSAT_TIME] < FF[k, F_RESUME_S] - 1e-12
            OB[f, OB_FROZEN] = ((FB[k, FB_FREEZE] and held) or OB[f, OB_NO_ESTIMATE]
                                or OB[f, OB_AT_REST] or OB[f, OB_STALE]
                                or RB[r0 + 1 + f - a, RB_LOST])
            OB[f, OB_ESTIMATING] = not OB[f, OB_FROZEN]
        for f in range(a, b):  # the slope estimator (docs/slopes.md, Eq. S4)
            if OB[f, OB_EST_SLOPE] and not OB[f, OB_FROZEN]:
                for j in range(2):
                    # Delta_hat_dot = gamma (e_dot + p e)   (Eq. S4)
                    OF[f, O_SLOPE_HAT + j] += dt * OF[f, O_SLOPE_GAIN] * (
                        OF[f, O_E_DOT + j] + OF[f, O_P] * OF[f, O_E + j])
        # Eqs. 45-48, with each follower's robust modification (docs/robust-adaptation.md)
        robust_estimators_inplace(theta[a:b], rates[a:b], OB[a:b, OB_FROZEN], dt,
                                  OI[a:b, OI_ADAPT], OF[a:b, O_EST_MAX:O_EST_MAX + 4],
                                  OF[a:b, O_EST_INIT:O_EST_INIT + 4], OF[a:b, O_SIGMA],
                                  OF[a:b, O_DEAD_ZONE], OF[a:b, O_E:O_E + 2])
    for k in range(FF.shape[0]):
        if FB[k, FB_ACTIVE] and (step + 1 >= FI[k, FI_STEPS] or FB[k, FB_ABORTED]
                                 or (FB[k, FB_UNTIL_END] and FB[k, FB_FINISHED])):
            FB[k, FB_ACTIVE] = False
            FB[k, FB_STOPPED] = True
            stopped = True
    return (AFTER_NEWS if news else 0) | (AFTER_STOPPED if stopped else 0)


# -- the compiled mission loop: many steps per call -------------------------------------
#: why :func:`_run` returned to Python (one reason at a time; the stage to resume is saved)
Y_DONE, Y_YIELD, Y_REFILL, Y_DUE, Y_POST, Y_PHYSICS, Y_CONTACT, Y_NEWS, Y_WARNING, Y_FULL = range(10)
#: the loop's own integer state (LI): the stage of the step under way (0 top, 1 after the
#: mission step, 2 physics, 3 after the physics, 4 end of step), the step index, the log
#: row, active fleets, the step of the next draw refill, the step to yield at, the logging
#: decimation, the status bits of the last _post/_after, MuJoCo's warnings seen so far
(L_STAGE, L_K, L_ROW, L_N_ACTIVE, L_NEXT_REFILL, L_K_END, L_LOG_EVERY, L_STATUS, L_WARN,
 L_ROW_BASE) = range(10)
L_LEN = 10
# the log tuple's order (rover_mj.record.FIELDS)
_LT, _LXY, _LV, _LH, _LMU, _LBETA, _LZONE, _LTHETA, _LFD, _LFA, _LSAT, _LSIG = range(12)
_LVC, _LWC, _LPSI, _LVM, _LWM, _LLAM, _LPHASE, _LERR, _LE, _LED, _LEST, _LINF = range(12, 24)
_LV_N, _LVD, _LQN, _LQS, _LERR_P, _LW0, _LRS, _LRE, _LXS, _LVS, _LZ, _LSH = range(24, 36)
assert FIELD_NAMES == ("t_s", "xy_m", "v_m_s", "heading_rad", "mu", "beta_s_per_m", "zone",
                       "theta", "f_desired_n", "f_applied_n", "saturated", "signal", "v_cmd_m_s",
                       "omega_cmd_rad_s", "psi_cmd_rad", "v_mission_m_s", "omega_mission_rad_s",
                       "speed_factor", "phase", "formation_error", "e_m", "e_dot_m_s",
                       "estimating", "in_formation", "lyapunov", "lyapunov_rate", "q_n_m",
                       "q_s_m", "formation_error_perceived", "omega_0_rad_s", "route_s_m",
                       "cross_track_m", "xy_sensed_m", "v_sensed_m_s", "z_m", "slope_hat"), \
    "the log tuple's indices above follow rover_mj.record.FIELDS"


@njit_inline
def _put1(buf: np.ndarray, row: int, off: int, src: np.ndarray) -> None:
    for i in range(src.shape[0]):
        buf[row, off + i] = src[i]


@njit_inline
def _put2(buf: np.ndarray, row: int, off: int, src: np.ndarray) -> None:
    w = src.shape[1]
    for i in range(src.shape[0]):
        for j in range(w):
            buf[row, off + i * w + j] = src[i, j]


@njit_inline
def _put_col(buf: np.ndarray, row: int, off: int, src: np.ndarray, col: int, width: int) -> None:
    """Columns col:col + width of every row of ``src`` (a packed state array)."""
    for i in range(src.shape[0]):
        for j in range(width):
            buf[row, off + i * width + j] = src[i, col + j]


@njit_inline
def _log_before(log: tuple, off: np.ndarray, row: int, t: float, obs: tuple,
                theta: np.ndarray, xs: np.ndarray, vs: np.ndarray, z: np.ndarray) -> None:
    """What step ``row`` acts on: the observation and the estimates it uses (packed row)."""
    xy, v, heading, speed, mu, beta, zone, f_applied, saturated = obs
    lf, lb, li = log
    lf[row, off[_LT]] = t
    _put2(lf, row, off[_LXY], xy)
    _put2(lf, row, off[_LV], v)
    _put1(lf, row, off[_LH], heading)
    _put1(lf, row, off[_LMU], mu)
    _put1(lf, row, off[_LBETA], beta)
    _put1(li, row, off[_LZONE], zone)
    o = off[_LTHETA]
    for f in range(theta.shape[0]):
        for i in range(4):
            for j in range(2):
                lf[row, o + 8 * f + 2 * i + j] = theta[f, i, j]
    _put2(lf, row, off[_LXS], xs)  # what the laws see (the truth without a sensing model)
    _put2(lf, row, off[_LVS], vs)
    _put1(lf, row, off[_LZ], z)  # the ground's height under each rover (0: flat)


@njit_inline
def _log_after(log: tuple, off: np.ndarray, row: int, f_desired: np.ndarray, obs: tuple,
               FF: np.ndarray, RB: np.ndarray, OF: np.ndarray, OB: np.ndarray,
               phase: np.ndarray) -> None:
    """What the step computed (packed row)."""
    lf, lb, li = log
    _put2(lf, row, off[_LFD], f_desired)
    _put2(lf, row, off[_LFA], obs[7])
    _put1(lb, row, off[_LSAT], obs[8])
    _put_col(lb, row, off[_LSIG], RB, RB_SIGNAL_ON, 1)
    _put_col(lf, row, off[_LVC], FF, F_V_CMD, 1)
    _put_col(lf, row, off[_LWC], FF, F_W_CMD, 1)
    _put_col(lf, row, off[_LPSI], FF, F_PSI_CMD, 1)
    _put_col(lf, row, off[_LVM], FF, F_V_T, 1)
    _put_col(lf, row, off[_LWM], FF, F_W_T, 1)
    _put_col(lf, row, off[_LLAM], FF, F_LAM, 1)
    _put1(li, row, off[_LPHASE], phase)
    _put_col(lf, row, off[_LERR], FF, F_E_FORMATION, 1)
    _put_col(lf, row, off[_LE], OF, O_E, 2)
    _put_col(lf, row, off[_LED], OF, O_E_DOT, 2)
    _put_col(lb, row, off[_LEST], OB, OB_ESTIMATING, 1)
    _put_col(lb, row, off[_LINF], OB, OB_INFORM, 1)
    _put_col(lf, row, off[_LV_N], OF, O_V, 1)
    _put_col(lf, row, off[_LVD], OF, O_V_DOT, 1)
    _put_col(lf, row, off[_LQN], OF, O_SLOT, 1)
    _put_col(lf, row, off[_LQS], OF, O_SLOT + 1, 1)
    _put_col(lf, row, off[_LERR_P], FF, F_E_PERCEIVED, 1)
    _put_col(lf, row, off[_LW0], FF, F_OMEGA0, 1)
    _put_col(lf, row, off[_LRS], FF, F_ROUTE_S, 1)
    _put_col(lf, row, off[_LRE], FF, F_ROUTE_E, 1)
    _put_col(lf, row, off[_LSH], OF, O_SLOPE_HAT, 2)


@njit_hot
def _run(LI: np.ndarray, LF: np.ndarray, g: float, dt: float, S: tuple, C: tuple, P: tuple,
         work: np.ndarray, f_desired: np.ndarray, phase: np.ndarray, rows_run: np.ndarray,
         obs: tuple, yaw_rate: np.ndarray, compiled: bool, abi: np.ndarray, phys: tuple,
         touching: np.ndarray, fleet_of_rover: np.ndarray, log: tuple,
         log_off: np.ndarray, sensing: bool, SN: tuple, grades: tuple) -> int:
    """Run control steps (controllers, physics, log) until Python is needed; return why.

    Each step is _pre, _post, the plant's step (:func:`rover_mj.plant_kernel.physics_step`,
    or Python's Plant.step when a rover group has no compiled kernel), _after and the log
    rows, in that order, as one fleet's loop alone would run them. Python is needed for: a
    mission step due (Y_DUE), an event's text (Y_POST impassable, Y_CONTACT, Y_NEWS), a
    convoy path to grow (Y_POST), a lossy channel's draws to refill (Y_REFILL), the
    physics of a plain-Python adapter (Y_PHYSICS), the yield step ``LI[L_K_END]`` (sinks,
    monitors, stop requests: Y_YIELD), the end of every fleet (Y_DONE). ``LI`` keeps the
    stage to resume, so after Python's part the next call goes on where this one stopped.
    """
    FF, FB, FI, RF, RB, OF, OB, OI, theta, rates = S
    up_buf, up_rand, blackouts = C[8], C[9], C[10]  # (the up-links: _pre, _after; C, P: _post)
    sn_on, sn_params, sn_state, sn_rand, xs, vs = SN  # xs, vs: xy, v themselves without sensing
    xy, v, heading, speed, mu, beta, zone, f_applied, saturated = obs
    pm_idx, pm, wh_idx, wh, probe, scratch, zones, tables, geoms, elev = phys
    touching_now = geoms[2]
    while True:
        stage, k = LI[L_STAGE], LI[L_K]
        if stage == 0:
            if LI[L_N_ACTIVE] == 0:
                return Y_DONE
            if k >= LI[L_K_END]:
                return Y_YIELD
            if k >= LI[L_NEXT_REFILL]:
                return Y_REFILL  # Python refills, then this stage runs again
            logged = k % LI[L_LOG_EVERY] == 0
            if logged and LI[L_ROW] - LI[L_ROW_BASE] >= log[0].shape[0]:
                return Y_FULL  # (the window is full: drive's schedule prevents it)
            t = data_time(abi)
            LF[0] = t
            if sensing:  # what the laws see of this observation (rover_mj.sensing)
                sense_kernel(k, dt, xy, v, sn_on, sn_params, sn_state, sn_rand, FI[:, FI_SN_POS],
                             fleet_of_rover, FB[:, FB_ACTIVE], xs, vs)
            if logged:  # (row L_ROW of the run is row L_ROW - L_ROW_BASE of the window)
                _log_before(log, log_off, LI[L_ROW] - LI[L_ROW_BASE], t, obs, theta, xs, vs,
                            grades[5])
            LI[L_STAGE] = 1
            if _pre(t, FF, FB, FI, RF, RB, OF, OB, OI, up_buf):
                return Y_DUE
        elif stage == 1:
            LI[L_STAGE] = 2
            status = _post(LF[0], dt, g, S, C, P, xs, vs, xy, heading, yaw_rate, mu, beta,
                           f_desired, work, grades)
            if status:
                LI[L_STATUS] = status
                return Y_POST
        elif stage == 2:
            LI[L_STAGE] = 3
            if not compiled:
                return Y_PHYSICS  # Python: Plant.step and the collision events
            physics_step(abi, pm_idx, pm, wh_idx, wh, probe, scratch, f_desired, obs, yaw_rate,
                         zones, tables, geoms, elev)
            warned = warning_count(abi)
            if warned != LI[L_WARN]:  # instability, a reset, an overflow: Python stops the run
                LI[L_WARN] = warned
                return Y_WARNING
            new = False
            for i in range(touching.shape[0]):
                if touching_now[i] != touching[i]:
                    if touching_now[i] and FB[fleet_of_rover[i], FB_ACTIVE]:
                        new = True  # a rover began to touch an obstacle: the event's text
                    else:
                        touching[i] = touching_now[i]
            if new:
                return Y_CONTACT
        elif stage == 3:
            LI[L_STAGE] = 4
            status = _after(k, LF[0], dt, FF, FB, FI, RF, RB, OF, OB, OI, theta, rates, up_buf,
                            up_rand, blackouts, saturated, f_applied, heading, speed)
            if status & AFTER_NEWS:
                LI[L_STATUS] = status
                return Y_NEWS
        else:
            if k % LI[L_LOG_EVERY] == 0:
                _log_after(log, log_off, LI[L_ROW] - LI[L_ROW_BASE], f_desired, obs, FF, RB, OF,
                           OB, phase)
                LI[L_ROW] += 1
            for kk in range(FF.shape[0]):
                if FB[kk, FB_STOPPED]:
                    f_desired[FI[kk, FI_RS]:FI[kk, FI_RE]] = 0.0  # done: zero force from now on
                    rows_run[kk] = LI[L_ROW]
                    LI[L_N_ACTIVE] -= 1
                    FB[kk, FB_STOPPED] = False
            LI[L_K] = k + 1
            LI[L_STAGE] = 0


def logged_rows(steps: np.ndarray | int, log_every: int) -> np.ndarray:
    """Rows a log of ``steps`` control steps holds, logging every ``log_every``-th step
    (from step 0; no steps, no rows), elementwise."""
    steps = np.asarray(steps)
    return np.where(steps > 0, (steps - 1) // log_every + 1, 0)


def _check_run_args(duration_s: float | None, log_every: int) -> None:
    """A run's own arguments (a ValueError: they come from code, not from a file): log_every
    an integer >= 1, duration_s None or a number >= 0 (NaN and inf: check_run_size)."""
    if not (isinstance(log_every, int | np.integer) and not isinstance(log_every, bool)
            and log_every >= 1):
        raise ValueError(f"log_every must be an integer >= 1, got {log_every!r}")
    if duration_s is not None and duration_s < 0:
        raise ValueError(f"duration_s must be >= 0 (or None: the mission's), got {duration_s!r}")


def check_run_size(scs: Sequence[Scenario], duration_s: float | None = None,
                   log_every: int = 1, bounded: bool = False) -> None:
    """Refuse, before anything runs or is written, a run whose steps exceed MAX_STEPS or
    (unless ``bounded``: it keeps no whole log) whose log would exceed MAX_LOG_BYTES: an
    InputError naming the key that sets its length
    (``--duration`` when given, else the scenario's ``duration_s`` or ``physics.dt_s``)."""
    from .errors import InputError

    nf = sum(len(sc.rovers) - 1 for sc in scs)
    layout = LogLayout(sum(len(sc.rovers) for sc in scs), nf, len(scs))
    most = 0
    for sc in scs:
        total = run_time_s(sc) if duration_s is None else float(duration_s)
        steps = total / sc.physics.dt_s
        if not (math.isfinite(steps) and steps <= MAX_STEPS):
            raise InputError(*run_length_key(sc, duration_s), f"{total:g} s at dt = {sc.physics.dt_s:g} s is "
                             f"{steps:.3g} steps, more than the {MAX_STEPS:.3g} a run may take")
        most = max(most, int(round(steps)))
    rows = int(logged_rows(most, max(1, log_every)))
    need = rows * layout.row_bytes
    if need > MAX_LOG_BYTES and not bounded:
        raise InputError(*run_length_key(scs[0], duration_s),
                         f"the run's log would take {need / 2**30:.1f} GiB ({rows} rows of "
                         f"{layout.row_bytes} bytes), more than the {MAX_LOG_BYTES / 2**30:.0f} "
                         "GiB a run may hold: run shorter, log less often, or split it")


def _groups(downs_per_fleet: list[list]) -> list[int]:
    """Per follower of every fleet (``downs_per_fleet``: each fleet's followers' down-link
    ChannelSpecs): at the first of a run of followers whose down-links have the same delay
    and no loss, the run's length; 0 at its other members (they hear the same messages, so
    one law call serves them all: as fast as one call per fleet)."""
    out: list[int] = []
    for downs in downs_per_fleet:
        f = 0
        while f < len(downs):
            e = f + 1
            if _plain(downs[f]):
                while (e < len(downs) and _plain(downs[e])
                       and downs[e].delay_s == downs[f].delay_s):
                    e += 1
            out += [e - f] + [0] * (e - f - 1)
            f = e
    return out


def _plain(link) -> bool:
    """A link that loses nothing and has a fixed delay (ChannelSpec)."""
    return (link.drop_probability == 0.0 and not link.blackouts_s
            and link.burst_enter_probability == 0.0 and link.jitter_s == 0.0)


def _ring_capacity(delays_s: np.ndarray, dt: float) -> int:
    """Entries a FIFO with these delays can hold in flight (one message per step)."""
    return int(math.ceil(float(np.max(delays_s, initial=0.0)) / dt)) + 4


class _CloseUp:
    """A close-up after a lost rover, deferred to the end of the ladder that was under way
    (kept with the fleet's timed faults, in time order)."""

    def __init__(self, t_s: float) -> None:
        self.t_s = t_s


class FleetLoop:
    """The controllers of the fleets ``scs`` (with terrains ``tms``) of one plant, whose
    rovers are ``slices`` of it: ``run()`` returns one Result per fleet, each as
    :meth:`Simulation.run` returns it alone."""

    def __init__(self, plant, scs: Sequence[Scenario], tms: Sequence[TerrainMap],
                 slices: Sequence[slice], rand_block: int = RAND_BLOCK,
                 path_capacity: int = PATH_CAPACITY) -> None:
        """``rand_block``: random draws kept per lossy channel; ``path_capacity``: convoy
        path samples before the buffer doubles (small values exercise both in tests)."""
        for sc, tm in zip(scs, tms, strict=True):  # (a terrain from code: not checked at load)
            check_starts_clear(sc, tm)
        most = max((sl.stop - sl.start for sl in slices), default=1)
        if rand_block < most or path_capacity < 2:
            raise ValueError(f"rand_block must hold a step's draws (>= {most}) and "
                             f"path_capacity >= 2, got {rand_block} and {path_capacity}")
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
        lead = [sc.rovers[0] for sc in scs]
        fol = [r for sc in scs for r in sc.rovers[1:]]
        co = [sc.coordination for sc in scs]
        cms = [sc.comms for sc in scs]
        # packed state (see the schemas) and Python's named views of it
        self.FF, self.FB, self.FI = (np.zeros((kk, _width(FLEET_FLOAT))),
                                     np.zeros((kk, _width(FLEET_BOOL)), bool),
                                     np.zeros((kk, _width(FLEET_INT)), np.int64))
        self.RF, self.RB = np.zeros((n_all, _width(ROVER_FLOAT))), \
            np.zeros((n_all, _width(ROVER_BOOL)), bool)
        self.OF, self.OB, self.OI = (np.zeros((nf_all, _width(FOLLOWER_FLOAT))),
                                     np.zeros((nf_all, _width(FOLLOWER_BOOL)), bool),
                                     np.zeros((nf_all, _width(FOLLOWER_INT)), np.int64))
        self.fl = fl = Columns((self.FF, FLEET_FLOAT), (self.FB, FLEET_BOOL),
                               (self.FI, FLEET_INT))
        self.rv = rv = Columns((self.RF, ROVER_FLOAT), (self.RB, ROVER_BOOL))
        self.fo = fo = Columns((self.OF, FOLLOWER_FLOAT), (self.OB, FOLLOWER_BOOL),
                               (self.OI, FOLLOWER_INT))
        fl.rs[:] = [sl.start for sl in slices]
        fl.re[:] = [sl.stop for sl in slices]
        fl.fs[:], fl.fe[:] = f_start[:-1], f_start[1:]
        mass = plant.mass_kg
        fl.k_p[:], fl.k_i[:] = [r.k_p_s1 for r in lead], [r.k_i_s2 for r in lead]
        fl.omega_tau[:] = [r.omega_filter_s for r in lead]
        fl.fmax_per_kg[:] = plant.f_max_n[fl.rs] / mass[fl.rs]
        fl.accel[:] = [sc.shaping.accel_m_s2 for sc in scs]
        fl.ramp[:] = [sc.shaping.turn_ramp_s for sc in scs]
        fl.psi_cmd[:] = [np.deg2rad(r.start_heading_deg) for r in lead]
        fl.w_t0[:] = -np.inf
        fl.m_state[:] = M_NEW
        fl.m_turn_to[:] = np.inf
        fl.lad_len_s[:] = 1.0
        fl.size_m[:] = 1.0
        fl.adapt[:] = [c.speed_adaptation for c in co]
        fl.reg_lam[:], fl.lam[:] = 1.0, 1.0
        fl.restore[:] = [c.restore_per_s for c in co]
        fl.hold_s[:] = [c.hold_s for c in co]
        fl.tol[:] = [(c.in_formation_tol_m, c.in_formation_tol_m_s, c.in_formation_hold_s)
                     for c in co]
        fl.freeze[:] = [c.freeze_estimates for c in co]
        fl.stall_s[:] = [c.stall_s for c in co]
        fl.resume_s[:] = [c.estimate_resume_s for c in co]
        fl.resend_s[:] = [c.resend_s for c in cms]
        fl.expiry_s[:] = [c.expiry_s for c in cms]
        fl.last_sent[:] = -np.inf
        per_fleet = [follower_links(sc.comms, sc.rovers) for sc in scs]
        links = [lk for fleet in per_fleet for lk in fleet]
        # a direction draws random numbers if a link of it loses messages or has jitter
        lossy = [(any(d.drop_probability > 0 or d.burst_enter_probability > 0 or d.jitter_s > 0
                      for d, _ in fleet),
                  any(u.drop_probability > 0 or u.burst_enter_probability > 0 or u.jitter_s > 0
                      for _, u in fleet))
                 for fleet in per_fleet]
        if links:
            fo.group[:] = _groups([[d for d, _ in fleet] for fleet in per_fleet])
            fo.dn_delay[:] = [d.delay_s for d, _ in links]
            fo.dn_p[:] = [d.drop_probability for d, _ in links]
            fo.up_delay[:] = [u.delay_s for _, u in links]
            fo.up_p[:] = [u.drop_probability for _, u in links]
            fo.burst[:] = [(d.burst_enter_probability, d.burst_exit_probability,
                            d.burst_drop_probability, u.burst_enter_probability,
                            u.burst_exit_probability, u.burst_drop_probability)
                           for d, u in links]
            fo.jitter[:] = [(d.jitter_s, u.jitter_s) for d, u in links]
        self._block = rand_block
        fl.dn_pos[:], fl.up_pos[:] = rand_block, rand_block
        rv.tau[:] = [r.saturation_delay_s for sc in scs for r in sc.rovers]
        rv.latched[:] = np.inf
        rv.mass[:] = mass
        if fol:
            fo.k[:], fo.c[:] = [r.k_s2 for r in fol], [r.c_s1 for r in fol]
            fo.p[:] = [r.p_s1 for r in fol]
            fo.no_estimate[:] = [not r.estimate for r in fol]
            fo.adapt[:] = [ADAPTATION[r.adaptation] for r in fol]
            fo.est_max[:] = [(r.mu_hat_max, r.mu_hat_max, r.beta_hat_max_s_per_m,
                              r.beta_hat_max_s_per_m) for r in fol]
            fo.est_init[:] = [(r.mu_hat0, r.mu_hat0, r.beta_hat0_s_per_m, r.beta_hat0_s_per_m)
                              for r in fol]
            fo.sigma[:] = [r.sigma_s1 for r in fol]
            fo.dead_zone[:] = [r.dead_zone_m for r in fol]
            fo.est_slope[:] = [r.estimate_slope for r in fol]
            fo.slope_gain[:] = [r.slope_gain_s2 for r in fol]
        fo.lv_time[:], fo.last_sent_each[:], fo.best_err[:] = -np.inf, -np.inf, np.inf
        fo.unsat_time[:] = np.inf  # never saturated: estimating from the first step
        self.theta = np.zeros((nf_all, 4, 2))  # estimates (see rover_mj.laws.follower)
        if fol:
            self.theta[:, 0:2, :] = np.array([r.mu_hat0 for r in fol])[:, None, None]
            self.theta[:, 2:4, :] = np.array([r.beta_hat0_s_per_m for r in fol])[:, None, None]
        self.rates = np.zeros((nf_all, 4, 2))
        self._work = np.zeros((8, max(nfs, default=0) + 2, 2))
        # channels: a down-link ring per fleet, an up-link FIFO per follower, random draws
        cd = _ring_capacity(fo.dn_delay + fo.jitter[:, 0], dt)
        cu = _ring_capacity(fo.up_delay + fo.jitter[:, 1], dt)
        self.dn_arr, self.dn_lead = np.zeros((kk, cd)), np.zeros((kk, cd, MSG_COLS))
        self.dn_conv, self.dn_slot = np.zeros((kk, cd), bool), np.zeros((nf_all, cd, SLOT_COLS))
        self.dn_lost = np.zeros((nf_all, cd), bool)  # each follower's own losses
        self.dn_jit = np.zeros((max(nf_all, 1), cd))  # ... and random delays (s)
        self.msg_lead, self.msg_slot = np.zeros((nf_all, MSG_COLS)), np.zeros((nf_all, SLOT_COLS))
        self.up_buf = np.zeros((nf_all, cu, REP_COLS))
        # each follower link's blackout windows (docs/coordination.md), [start, end), inf-padded
        most = max((len(lk.blackouts_s) for pair in links for lk in pair), default=0)
        self.blackouts = np.full((max(nf_all, 1), 2, max(most, 1), 2), np.inf)
        for f, pair in enumerate(links):
            for d, lk in enumerate(pair):
                for w, (t0, t1) in enumerate(lk.blackouts_s):
                    self.blackouts[f, d, w] = (t0, t1)
        self.msg_ext = np.zeros((1, MSG_COLS))  # scratch: an extrapolated leader message
        fl.extrapolate[:] = [c.on_stale == "extrapolate" for c in cms]
        fl.wait_expired[:] = [c.on_report_expired == "wait" for c in cms]
        self.dn_rand, self.up_rand = np.zeros((kk, rand_block)), np.zeros((kk, rand_block))
        # each fleet's lossy direction draws from its own Generator (one stream per direction,
        # one draw per lossy link and message, followers in order)
        self._rng = [(np.random.default_rng(stream_seed(sc.seed, 0)) if dn else None,
                      np.random.default_rng(stream_seed(sc.seed, 1)) if up else None)
                     for (dn, up), sc in zip(lossy, scs, strict=True)]
        self.refills = 0  # block refills of lossy channels' draws so far
        # sensing models (rover_mj.sensing): per rover, a normal stream per fleet
        self.sn_on, self.sn_params = sensing_params([r for sc in scs for r in sc.rovers], dt)
        self.sn_state = np.zeros((n_all, STATE_COLS))
        self._sensing = bool(self.sn_on.any())
        self.xs, self.vs = np.zeros((n_all, 2)), np.zeros((n_all, 2))
        sensed = [int(self.sn_on[sl].sum()) for sl in slices]
        fl.sensed[:] = [n > 0 for n in sensed]
        # (a block holds at least 64 steps of the most sensed fleet's draws)
        sn_block = max(SENSE_BLOCK, 64 * DRAWS * max(sensed, default=0)) if self._sensing else 1
        self.sn_rand = np.zeros((kk, sn_block))
        fl.sn_pos[:] = sn_block
        # draws a step may take per fleet: per follower one loss draw and, on a bursty link, a
        # state draw and a bad-state loss draw, and a jittered link's delay draw
        bursty = [any(d.burst_enter_probability > 0 or u.burst_enter_probability > 0
                      for d, u in fleet) for fleet in per_fleet]
        jittery = [any(d.jitter_s > 0 or u.jitter_s > 0 for d, u in fleet) for fleet in per_fleet]
        nfk = [max(1, int(x)) * (1 + (2 if b else 0) + (1 if j else 0))
               for x, b, j in zip(fl.fe - fl.fs, bursty, jittery, strict=True)]
        if rand_block < max(nfk, default=1):  # (else a refill could never cover a step)
            raise ValueError(f"rand_block must hold a step's draws (>= {max(nfk)}: loss, "
                             f"burst and jitter draws per follower), got {rand_block}")
        self._draw_streams = [
            ([dn for dn, _ in self._rng], self.dn_rand, fl.dn_pos, nfk, False),
            ([up for _, up in self._rng], self.up_rand, fl.up_pos, nfk, False),
            ([np.random.default_rng(stream_seed(sc.seed, 2)) if n else None
              for n, sc in zip(sensed, scs, strict=True)], self.sn_rand, fl.sn_pos,
             [DRAWS * n for n in sensed], True)]
        self._refill(0)
        # the leader's path as each follower records it from its messages (convoy)
        cap, nfa = path_capacity, max(nf_all, 1)
        self.path_xy, self.path_psi, self.path_s = (np.zeros((nfa, cap, 2)), np.zeros((nfa, cap)),
                                                    np.zeros((nfa, cap)))
        # Python-side state, touched only when something happens
        self.missions = [Mission(sc) for sc in scs]
        # route missions: each fleet's route as piece rows (rover_mj.route)
        plans = [m.route for m in self.missions]
        most_pieces = max((p.pieces.shape[0] for p in plans if p is not None), default=1)
        self.route_pc = np.zeros((kk, most_pieces, PIECE_COLS))
        for k, (plan, sc) in enumerate(zip(plans, scs, strict=True)):
            if plan is not None:
                self.route_pc[k, :plan.pieces.shape[0]] = plan.pieces
                fl.route_n[k] = plan.pieces.shape[0]
            fl.route_look[k] = sc.guidance.lookahead_m
            fl.route_ramp[k] = sc.guidance.curvature_ramp_m
        fl.m_s1[:] = np.inf
        # timed faults per fleet, in time order (docs/faults.md)
        self._faults: list[list] = [sorted(sc.faults, key=lambda f: f.t_s) for sc in scs]
        fl.fault_t[:] = [fs[0].t_s if fs else np.inf for fs in self._faults]
        self.segment: list = [None] * kk
        self.formation: list = [None] * kk
        self.events: list[list[Event]] = [[] for _ in range(kk)]
        self._signal_prev = np.zeros(n_all, dtype=bool)
        self._inform_prev = np.zeros(nf_all, dtype=bool)
        self._touching = np.zeros(n_all, dtype=bool)
        self._fleet_of_rover = np.repeat(np.arange(kk), [sl.stop - sl.start for sl in slices])
        for k, sc in enumerate(scs):
            self._set_formation(k, sc.formation)
        self.f_desired = np.zeros((n_all, 2))
        self._mu_eff, self._beta_eff = np.zeros(n_all), np.zeros(n_all)  # (slopes: _post)
        self.LI, self.LF = np.zeros(L_LEN, dtype=np.int64), np.zeros(1)  # see _run
        self.python_steps = 0  # physics steps run through Plant.step (the per-step fallback)

    # -- rare, per fleet ---------------------------------------------------------------
    def _refill(self, step: int) -> None:
        """Top up the random draws that could run out in a step: lossy channels' uniform
        draws (one per lossy link and message) and sensing models' normal draws
        (rover_mj.sensing.DRAWS per sensed rover and sample)."""
        left: list[int] = []
        for gen, buf, pos, need, normal in self._draw_streams:
            for k in range(self.kk):
                g = gen[k]
                if g is None or need[k] == 0:
                    continue
                block = buf.shape[1]
                if pos[k] + need[k] > block:
                    self.refills += 1
                    rest = buf[k, pos[k]:].copy()
                    buf[k, :rest.size] = rest
                    fresh = block - rest.size
                    buf[k, rest.size:] = g.standard_normal(fresh) if normal else g.random(fresh)
                    pos[k] = 0
                left.append(int(block - pos[k]) // int(need[k]))
        # steps until some stream could run out again
        self._next_refill = step + min(left, default=1 << 62)

    def _set_formation(self, k: int, formation, t_s: float = 0.0, ladder_s: float = 0.0,
                       close_up: bool = False) -> None:
        """Fleet k's formation is now ``formation`` (at once, or by a ladder of ``ladder_s``
        from ``t_s``). Its slots go to the followers that are not lost, in order: a line,
        column, convoy or wedge closes up without a lost follower; a general formation
        keeps every slot where it is (docs/faults.md)."""
        fl, fo = self.fl, self.fo
        a, b = int(fl.fs[k]), int(fl.fe[k])
        nf = b - a
        lost = self.rv.lost[int(fl.rs[k]) + 1:int(fl.re[k])]
        if lost.any() and formation.shape != "general":
            keep = ~lost
            q_n, q_s = fo.slot[a:b, 0].copy(), fo.slot[a:b, 1].copy()  # (a lost one's: unused)
            q_n[keep], q_s[keep] = slots(formation, int(keep.sum()))
        else:
            q_n, q_s = slots(formation, nf)
        moves = not (np.array_equal(q_n, fo.slot[a:b, 0]) and np.array_equal(q_s, fo.slot[a:b, 1]))
        if close_up and not moves:
            pass  # nobody's slot changes: no ladder (the speed rule never pauses)
        elif ladder_s > 0 and nf:
            lad = Ladder(fo.slot[a:b, 0].copy(), fo.slot[a:b, 1].copy(), q_n, q_s, t_s, ladder_s)
            fo.lad[a:b] = lad.table()
            fl.lad_on[k], fl.lad_t0[k], fl.lad_len_s[k] = True, lad.t0, lad.T
            # a close-up keeps the speed rule on: the followers left may be saturated
            fl.lad_adapt[k] = close_up
        else:
            fl.lad_on[k] = False
            fo.slot[a:b, 0], fo.slot[a:b, 1] = q_n, q_s
            fo.slot[a:b, 2:6] = 0.0
        self.formation[k] = formation
        fl.convoy[k] = formation.shape == "convoy"
        fl.size_m[k] = formation_size_m(q_n[~lost], q_s[~lost])

    def _advance(self, k: int, t: float) -> None:
        """Mission.advance for a due fleet, and what a new segment changes (as Simulation)."""
        fl, m = self.fl, self.missions[k]
        seg = m.advance(t, bool(fl.all_inform[k]), float(fl.psi_cmd[k]), float(fl.w_cmd[k]),
                        float(fl.ramp[k]), float(fl.route_s[k]), bool(fl.arrived[k]))
        if m.events:
            for te, kind, text in m.drain_events():
                self.events[k].append(Event(te, kind, "", -1 if seg is None else seg.index, text))
        fl.aborted[k] = bool(m.aborted)
        if seg is not self.segment[k]:
            self.segment[k] = seg
            if (seg is not None and seg.formation is not self.formation[k]
                    and not fl.halt[k]):  # (a halted fleet stays in its formation)
                self._set_formation(k, seg.formation, t, seg.ladder_s)
                sl = self.slices[k]
                self.rv.latched[sl], self.rv.reg_active[sl] = np.inf, False  # regulator.reset()
            if seg is None:
                fl.finished[k] = True
        if seg is None:
            fl.m_state[k], fl.v_t[k], fl.w_t[k] = M_DONE, 0.0, 0.0
            fl.seg_adapt[k] = fl.rendezvous[k] = False
            fl.m_s1[k], fl.goal[k] = np.inf, 0.0
            return
        fl.m_s1[k] = seg.s1_m
        fl.goal[k] = seg.goal if seg.goal is not None else 0.0
        fl.arrived[k] = False
        fl.m_state[k] = M_RENDEZVOUS if seg.kind == "rendezvous" else M_MOVING
        fl.m_t0[k], fl.m_t1[k], fl.m_timeout[k] = seg.t0_s, seg.t1_s, seg.timeout_s
        fl.m_turn_to[k], fl.m_psi_start[k] = seg.turn_to_rad, m.psi_start
        fl.seg_adapt[k], fl.rendezvous[k] = seg.adapt, seg.kind == "rendezvous"
        fl.v_t[k], fl.w_t[k] = seg.speed_m_s, seg.turn_rate_rad_s

    def _apply_faults(self, k: int, t: float) -> None:
        """Fleet k's faults due by ``t``: each changes the plant and is logged as an event."""
        faults, fl = self._faults[k], self.fl
        while faults and faults[0].t_s <= t + 1e-12:
            fault = faults.pop(0)
            if isinstance(fault, _CloseUp):  # a close-up that waited for a ladder
                if not fl.halt[k]:
                    self._set_formation(k, self.formation[k], t,
                                        self.scs[k].coordination.close_up_s, close_up=True)
                continue
            i = self.names[k].index(fault.rover)
            r = int(fl.rs[k]) + i
            rover = self.scs[k].rovers[i]
            if fault.kind == "f_max":
                f_max = rover.f_max_n * fault.fraction
                self.plant.set_f_max(r, f_max)
                if i == 0:  # the leader's PI saturates at its F_max too (Eq. 30)
                    fl.fmax_per_kg[k] = f_max / self.plant.mass_kg[r]
                text = f"{fault.rover}: F_max degraded to {fault.fraction:.0%} ({f_max:g} N)"
            elif fault.kind == "actuator_dead":
                self.plant.set_actuator_dead(r, fault.axis)
                text = f"{fault.rover}: actuator {fault.axis} dead"
            else:
                text = self._lose(k, i, t)
            self.events[k].append(Event(t, "fault", fault.rover, fault.fraction, text))
        fl.fault_t[k] = faults[0].t_s if faults else np.inf

    def _lose(self, k: int, i: int, t: float) -> str:
        """Follower i of fleet k is lost at ``t``: it brakes to rest and falls silent (the
        compiled calls read ``lost``); the fleet does what coordination.on_rover_lost says.
        Returns the fault event's text."""
        fl, rv, sc = self.fl, self.rv, self.scs[k]
        r = int(fl.rs[k]) + i
        rv.lost[r] = True
        rv.latched[r], rv.reg_active[r] = np.inf, False  # the speed rule forgets its report
        name = self.names[k][i]
        co = sc.coordination
        a = int(fl.fs[k])
        keep = ~rv.lost[r - i + 1:int(fl.re[k])]
        if co.on_rover_lost == "stop":
            fl.halt[k] = True
            fl.size_m[k] = formation_size_m(self.fo.slot[a:a + keep.size, 0][keep],
                                            self.fo.slot[a:a + keep.size, 1][keep])
            return f"{name} lost: the fleet stops (coordination.on_rover_lost = \"stop\")"
        if fl.lad_on[k]:  # a ladder is under way: the close-up follows it, from rest
            end = float(fl.lad_t0[k] + fl.lad_len_s[k])
            self._faults[k].insert(0, _CloseUp(end))
            self._faults[k].sort(key=lambda f: f.t_s)
        else:
            self._set_formation(k, self.formation[k], t, co.close_up_s, close_up=True)
        left = int((~rv.lost[int(fl.rs[k]) + 1:int(fl.re[k])]).sum())
        return (f"{name} lost: the formation closes up over {co.close_up_s:g} s without it "
                f"({left} follower{'s' if left != 1 else ''} left; "
                "coordination.on_rover_lost = \"continue\")")

    def _stale_events(self, t: float) -> None:
        """Followers whose leader state went stale (they brake to a stop) or fresh again."""
        fl, fo = self.fl, self.fo
        for f in np.flatnonzero(fo.stale_new):
            kf = int(np.searchsorted(fl.fe, f, side="right"))
            name = self.names[kf][f - int(fl.fs[kf]) + 1]
            kind = "leader_lost" if fo.stale[f] else "leader_heard"
            self.events[kf].append(rover_event(t, kind, name, float(fl.expiry_s[kf])))
        fo.stale_new[:] = False
        for k in np.flatnonzero(fl.waiting_new):
            if fl.waiting[k]:
                text = "a follower's report expired: the fleet waits (comms.on_report_expired)"
            else:
                text = "every follower is heard again: the fleet goes on"
            self.events[k].append(Event(t, "fleet_waits" if fl.waiting[k] else "fleet_resumes",
                                        "", float(fl.expiry_s[k]), text))
        fl.waiting_new[:] = False

    def _impassable_events(self, t: float) -> None:
        fl, rv = self.fl, self.rv
        for k in np.flatnonzero(fl.impassable_new):
            sl = self.slices[k]
            i = int(np.argmin(rv.latched[sl])) if rv.reg_active[sl].any() else -1
            self.events[k].append(rover_event(t, "impassable", self.names[k][i],
                                              rv.lv_speed[sl][i]))
        fl.impassable_new[:] = False

    def _tip_events(self, t: float) -> None:
        """Rovers whose chassis leans more than TIP_ANGLE_RAD: a ``tipped`` event, once each
        (value: the tilt, rad). The run goes on: the fleet's speed rule and policies see a
        rover that no longer follows (docs/physics.md, "Slopes")."""
        tilt = self.plant.tilt_rad()
        for i in np.flatnonzero((tilt > TIP_ANGLE_RAD) & ~self._tipped
                                & self.fl.active[self._fleet_of_rover]):
            self._tipped[i] = True
            k = int(self._fleet_of_rover[i])
            name = self.names[k][i - self.slices[k].start]
            self.events[k].append(Event(t, "tipped", name, float(tilt[i]),
                                        f"{name} tipped over ({math.degrees(tilt[i]):.0f} deg "
                                        "from the vertical)"))

    def _warning_events(self, t: float) -> None:
        """MuJoCo warned during the step at ``t`` (a non-finite or huge state or control, a
        reset, a contact or constraint overflow): the world's state can no longer be
        trusted, so every active fleet stops here with a ``mujoco_warning`` event naming the
        rover where MuJoCo says one (docs/mission-loop.md). Nothing is swallowed."""
        fl = self.fl
        for _kind, rover, what in self.plant.new_warnings():
            for k in np.flatnonzero(fl.active):
                sl = self.slices[k]
                name = self.names[k][rover - sl.start] if sl.start <= rover < sl.stop else ""
                who = f" at {name}" if name else ""
                text = (f"MuJoCo warned {what}{who} at t = {t:.3f} s: the simulation is "
                        "unstable, the run stops")
                self.events[k].append(Event(t, "mujoco_warning", name, t, text))
                if not self.missions[k].aborted:
                    self.missions[k].aborted = text
                fl.aborted[k] = True

    def _collision_events(self, t: float) -> None:
        plant = self.plant
        if not (plant.n_contacts or self._touching.any()):
            return
        now = plant.contacts()
        speed = plant.observe().speed_m_s
        for i in np.flatnonzero(now & ~self._touching & self.fl.active[self._fleet_of_rover]):
            k = int(self._fleet_of_rover[i])
            name = self.names[k][i - self.slices[k].start]
            self.events[k].append(rover_event(t, "collision", name, speed[i]))
        self._touching[:] = now

    def _flag_events(self, t: float) -> None:
        """Simulation._signals' and _stall's events, for the fleets where something changed."""
        fl, rv, fo = self.fl, self.rv, self.fo
        speed = self.plant.observe().speed_m_s
        for k in np.flatnonzero(fl.changed):  # (a fleet's last step included)
            sl, names = self.slices[k], self.names[k]
            a, b = int(fl.fs[k]), int(fl.fe[k])
            on, prev = rv.signal_on[sl], self._signal_prev[sl]
            for i in np.flatnonzero((on != prev) & ~rv.lost[sl]):  # (a lost rover is silent)
                kind = "saturation_reported" if on[i] else "saturation_cleared"
                self.events[k].append(rover_event(t, kind, names[i], speed[sl][i]))
            inf, iprev = fo.inform[a:b], self._inform_prev[a:b]
            for i in np.flatnonzero(inf & ~iprev & ~rv.lost[sl][1:]):
                self.events[k].append(rover_event(t, "in_formation", names[i + 1],
                                                  norm2(*fo.e[a + i])))  # (the flags' norm)
            prev[:] = on
            iprev[:] = inf
        for f in np.flatnonzero(fo.stall_new):
            kf = int(np.searchsorted(fl.fe, f, side="right"))
            name = self.names[kf][f - int(fl.fs[kf]) + 1]
            self.events[kf].append(rover_event(t, "rendezvous_stalled", name,
                                              norm2(fo.e[f, 0], fo.e[f, 1]), fl.stall_s[kf]))
        fo.stall_new[:] = False

    # -- the run -------------------------------------------------------------------------
    def run(self, duration_s: float | None = None, log_every: int = 1) -> list[Result]:
        """Run every fleet until its mission ends (or ``duration_s``); a fleet that is done
        gets zero force (and coasts to rest) while the others go on. One Result per fleet."""
        return self.drive(duration_s, log_every)

    def begin(self, duration_s: float | None = None, log_every: int = 1,
              window_rows: int | None = None) -> None:
        """Allocate the log (the whole run's rows, or a sliding window of ``window_rows``);
        every fleet with steps to run becomes active."""
        fl = self.fl
        _check_run_args(duration_s, log_every)
        # (before anything is allocated; a window holds no whole log)
        check_run_size(self.scs, duration_s, log_every, bounded=window_rows is not None)
        expected = np.zeros(len(self.scs), dtype=np.int64)
        for k, sc in enumerate(self.scs):
            likely, total = run_times_s(sc) if duration_s is None else (duration_s, duration_s)
            fl.until_end[k] = duration_s is None and sc.duration_s <= 0
            fl.steps[k] = int(round(total / self.dt))
            expected[k] = int(round(likely / self.dt))
        self.planned_rows = logged_rows(fl.steps, log_every)
        rows = int(self.planned_rows.max(initial=0))
        if window_rows is not None:
            rows = min(rows, window_rows)
        # the log's pages are mapped at once for the rows the run is expected to write: a
        # route mission's log (or a timed one's with turns that end on a heading) is sized
        # for ROUTE_TIME_MARGIN x their nominal time, the rest is mapped only if written
        likely_rows = int(logged_rows(expected, log_every).max(initial=0))
        self.__dict__.pop("_log", None)  # (a run before: its log goes before the next comes)
        self._log = _Log(rows, self.plant.n, self.kk, len(self.fo.k), likely_rows)
        fl.active[:] = fl.steps > 0
        self._rows_run = np.zeros(self.kk, dtype=np.int64)
        # the phase each fleet is in: a second run goes on with the first one's mission
        self._phase = np.array([seg.index if seg is not None else -1 for seg in self.segment],
                               dtype=np.int32)
        LI = self.LI
        LI[:] = 0
        LI[L_N_ACTIVE] = int(fl.active.sum())
        LI[L_LOG_EVERY] = log_every
        self.plant.reset_warnings()  # the run counts only its own
        LI[L_WARN] = 0
        LI[L_NEXT_REFILL] = self._next_refill
        self._plant_args = self.plant.kernel()

    @property
    def k(self) -> int:
        """Control steps run so far."""
        return int(self.LI[L_K])

    @property
    def row(self) -> int:
        """Log rows written so far."""
        return int(self.LI[L_ROW])

    def run_to(self, k_end: int) -> bool:
        """Run until ``k_end`` steps are done or every fleet has stopped; returns whether
        any fleet is still active. Python runs only where :func:`_run` asks for it."""
        LI, LF = self.LI, self.LF
        LI[L_K_END] = k_end
        compiled, abi, phys = self._plant_args
        plant = self.plant
        obs = (plant.xy_m, plant.v_m_s, plant.heading_rad, plant.speed_m_s, plant.mu,
               plant.beta_s_per_m, plant.zone, plant.f_applied_n, plant.saturated)
        S = (self.FF, self.FB, self.FI, self.RF, self.RB, self.OF, self.OB, self.OI, self.theta,
             self.rates)
        C = (self.dn_arr, self.dn_lead, self.dn_conv, self.dn_slot, self.dn_lost, self.msg_lead,
             self.msg_slot, self.dn_rand, self.up_buf, self.up_rand, self.blackouts, self.msg_ext,
             self.dn_jit)
        log = self._log.buffers
        # the laws' view of the rovers: sensed copies, or the truth itself (no sensing model)
        xs, vs = (self.xs, self.vs) if self._sensing else (plant.xy_m, plant.v_m_s)
        SN = (self.sn_on, self.sn_params, self.sn_state, self.sn_rand, xs, vs)
        elev = phys[9]  # (on, ramps, grid, meta, z, grad, grade, cos_t): Plant.kernel
        grades = (elev[0], elev[6], elev[7], self._mu_eff, self._beta_eff, elev[4])
        with plant.profiler_off():  # (the loop reads no mjData.timer)
            return self._run_to(LI, LF, obs, S, C, log, SN, grades, compiled, abi, phys)

    def _run_to(self, LI, LF, obs, S, C, log, SN, grades, compiled, abi, phys) -> bool:
        """:meth:`run_to`'s loop: the compiled calls and Python's part between them."""
        plant = self.plant
        while True:
            P = (self.path_xy, self.path_psi, self.path_s, self.route_pc)  # (path: may grow)
            args = (LI, LF, self.g, self.dt, S, C, P, self._work, self.f_desired, self._phase,
                    self._rows_run, obs, plant.yaw_rate_rad_s, compiled, abi, phys,
                    self._touching, self._fleet_of_rover, log, self._log.layout.offset,
                    self._sensing, SN, grades)
            compile_once(_run, args)  # (one process compiles, others load its cache)
            why = _run(*args)
            t = float(LF[0])
            if why == Y_DONE or why == Y_YIELD:
                plant.sync()
                return why == Y_YIELD
            if why == Y_REFILL:
                self._refill(int(LI[L_K]))
                LI[L_NEXT_REFILL] = self._next_refill
            elif why == Y_DUE:
                for i in np.flatnonzero(self.fl.due):
                    self._apply_faults(int(i), t)
                    self._advance(int(i), t)
                    seg = self.segment[i]
                    self._phase[i] = seg.index if seg is not None else -1
            elif why == Y_POST:
                if LI[L_STATUS] & POST_IMPASSABLE:
                    self._impassable_events(t)
                if LI[L_STATUS] & POST_PATH_FULL:
                    self._grow_path()
                if LI[L_STATUS] & POST_STALE:
                    self._stale_events(t)
            elif why == Y_PHYSICS:  # the per-step fallback (a plain-Python rover adapter)
                self.python_steps += 1
                plant.step(self.f_desired)
                if plant.warning_count() != LI[L_WARN]:
                    LI[L_WARN] = plant.warning_count()
                    self._warning_events(t)
                self._collision_events(t)
            elif why == Y_WARNING:
                plant.sync()
                self._warning_events(t)
            elif why == Y_CONTACT:
                plant.sync()
                self._collision_events(t)
            elif why == Y_NEWS:
                self._flag_events(t)
            elif why == Y_FULL:
                raise RuntimeError(f"the log window is full at row {int(LI[L_ROW])} (a bug)")

    def drive(self, duration_s: float | None = None, log_every: int = 1,
              sinks: dict[int, tuple] | None = None, block_s: float = 1.0,
              monitors: tuple = (), should_stop: Callable[[], bool] | None = None,
              threaded: bool = True, bounded: bool = False) -> list[Result]:
        """A whole run with what goes beside the loop: every fleet until its mission ends
        (or ``duration_s``); one Result per fleet.

        ``sinks``: fleet index -> sinks of that fleet. They get the fleet's rows in blocks
        (``write_block(log, start, stop)``, ``log`` a Result of views of the rows written so
        far); at the end, also after a stop request or an error, the last rows, then
        ``close(events)``, so their files are complete. With ``threaded`` (the default) the
        sinks write in a thread of their own while the loop computes the next block (the
        compiled loop releases the GIL): blocks are then ``block_s / 2`` of simulated time
        and the loop hands a block over only once the previous one is written, so a killed
        run still loses at most ``block_s`` (one block being written, one being computed).
        ``monitors``: ``(callable(), every_steps)``, called after every ``every_steps``-th
        step. ``should_stop()`` is polled every STOP_POLL_STEPS steps; when it returns True
        the run ends there and every Result's ``aborted`` says "interrupted". None of this
        changes a bit of the run (tests/test_one_loop.py).

        ``bounded``: memory bounded by the block, not by the run (docs/mission-loop.md,
        "Bounded runs"). The log is a sliding window of WINDOW_BLOCKS blocks, which the sinks
        read as it goes (their ``log.row0`` is the run's number of its row 0), and each
        Result returned is the fleet's :class:`rover_mj.digest.Digest`: every row_stride-th
        row, the last, and the metric series in ``Result.series``.
        """
        _check_run_args(duration_s, log_every)
        for _, every in monitors:
            if not (isinstance(every, int | np.integer) and every >= 1):
                raise ValueError(f"a monitor's every_steps must be an integer >= 1, got {every!r}")
        sinks = {k: tuple(v) for k, v in (sinks or {}).items() if v}
        threaded = threaded and (bool(sinks) or bounded)
        block_rows = max(1, int(round((block_s / 2 if threaded else block_s)
                                      / (self.dt * log_every))))
        history = block_rows + 1  # a slid window keeps the last block and the row before it
        window = history + WINDOW_BLOCKS * block_rows if bounded else None
        self.begin(duration_s, log_every, window)
        digests = {}
        if bounded:
            from .digest import Digest
            from .metrics import hull_radii

            for k in range(self.kk):
                tm = self.tms[k]
                digests[k] = Digest(self.names[k], int(self.planned_rows[k]), tm.zone_names(),
                                    self._phase_kinds(k), terrain=tm,
                                    radius_m=hull_radii(self.scs[k]))
                sinks[k] = (digests[k],) + sinks.get(k, ())
        views = {k: self.result_view(k) for k in sinks}
        writer = _SinkWriter(sinks, views, threaded)
        flushed, interrupted, base = 0, False, 0
        tippable = self.plant.can_tip
        self._tipped = np.zeros(self.plant.n, dtype=bool)
        try:
            while True:
                due = [np.iinfo(np.int64).max - 1]
                k = self.k
                if sinks:  # the step after which row (= step // log_every + 1) fills a block
                    due.append(max(k, (flushed + block_rows - 1) * log_every))
                due += [math.ceil(k / every) * every for _, every in monitors]
                if should_stop is not None:
                    due.append(math.ceil(k / STOP_POLL_STEPS) * STOP_POLL_STEPS)
                if tippable:
                    due.append(math.ceil(k / TIP_POLL_STEPS) * TIP_POLL_STEPS)
                active = self.run_to(min(due) + 1)
                j = self.k - 1  # the step just done (the yield comes after it)
                if j < 0:
                    break
                row = self.row
                if sinks and row - flushed >= block_rows:
                    writer.wait()  # the block before is written: the window may slide
                    if window is not None and row - base + block_rows > window:
                        base = self._slide(row - history, base)
                    writer.hand_over(self._ranges(sinks, flushed, row), base)
                    flushed = row
                for fn, every in monitors:
                    if j % every == 0:
                        fn()
                if tippable and j % TIP_POLL_STEPS == 0:
                    self._tip_events(float(self.LF[0]))
                if not active:
                    break
                if should_stop is not None and j % STOP_POLL_STEPS == 0 and should_stop():
                    interrupted = True
                    break
        finally:
            rows = self._fleet_rows()
            last = {k: (min(flushed, int(rows[k])), int(rows[k])) for k in sinks}
            writer.finish(last, self.events, base)
        if bounded:
            out = [self._with_meta(k, digests[k].result()) for k in range(self.kk)]
        else:
            out = self.results()
        if interrupted:
            for res in out:
                res.aborted = "interrupted"
        return out

    def _slide(self, first: int, base: int) -> int:
        """Move rows [first, row) of the window to its front; the run's row number of the
        window's row 0 from now on (``first``). No sink is reading the window meanwhile."""
        rows = self.row - first
        for buf in self._log.buffers:
            buf[:rows] = buf[first - base:first - base + rows].copy()
        self.LI[L_ROW_BASE] = first
        return first

    def _ranges(self, sinks: dict[int, tuple], start: int, stop: int) -> dict[int, tuple[int, int]]:
        """Rows [start, stop) of each fleet that has sinks (a fleet that stopped earlier has
        no rows past its own end)."""
        rows = self._fleet_rows()
        return {k: (min(start, int(rows[k])), min(stop, int(rows[k]))) for k in sinks}

    def _fleet_rows(self) -> np.ndarray:
        """(K,) rows each fleet has logged so far (a fleet that stopped: up to its end)."""
        return np.where(self.fl.active, self.row, self._rows_run)

    def results(self) -> list[Result]:
        """One Result per fleet (what it ran so far; copies)."""
        rows = self._fleet_rows()
        return [self._result(i, int(rows[i])) for i in range(self.kk)]

    def result_view(self, k: int) -> Result:
        """Fleet k's Result as views of the log under way (all its rows, written or not;
        the live event list): what sinks read block by block during a run of one fleet."""
        return self._result(k, self._log.rows, copy=False)

    def _grow_path(self) -> None:
        """Double every fleet's convoy path buffer (rare: PATH_CAPACITY samples are 41 m)."""
        cap = self.path_s.shape[1]
        for name in ("path_xy", "path_psi", "path_s"):
            old = getattr(self, name)
            new = np.zeros((old.shape[0], 2 * cap) + old.shape[2:])
            new[:, :cap] = old
            setattr(self, name, new)

    def _result(self, k: int, rows: int, copy: bool = True) -> Result:
        """Fleet k's own Result: its rows, its rovers, its followers."""
        fl, log = self.fl, self._log
        sl = self.slices[k]
        fsl = slice(int(fl.fs[k]), int(fl.fe[k]))
        res = Result.empty(self.names[k], 0, self.tms[k].zone_names())
        pick: dict[str, slice | int] = {"n": sl, "k": k, "f": fsl}
        for name, value in zip(FIELD_NAMES, log.arrays, strict=True):
            part = value[:rows]
            if AXIS[name] != "t":
                part = part[:, pick[AXIS[name]]]
            setattr(res, name, np.ascontiguousarray(part) if copy else part)
        return self._with_meta(k, res, copy)

    def _phase_kinds(self, k: int) -> dict[int, str]:
        """Fleet k's phase index -> kind (-1: done)."""
        return {i: ph.kind for i, ph in enumerate(self.scs[k].phases)} | {-1: "done"}

    def _with_meta(self, k: int, res: Result, copy: bool = True) -> Result:
        """``res`` with fleet k's phase kinds, events (a copy, or the live list) and abort."""
        res.phase_kinds = self._phase_kinds(k)
        res.events = list(self.events[k]) if copy else self.events[k]
        if res.series is not None:
            res.series.events, res.series.phase_kinds = res.events, res.phase_kinds
        res.aborted = self.missions[k].aborted
        return res


class _Log:
    """The logged rows of all fleets at once: packed row buffers (rover_mj.record.LogLayout)
    and ``arrays``, each field of rover_mj.record.FIELDS (in order) as a (T, N | K | F, ...)
    view of them; split per fleet by FleetLoop.results."""

    def __init__(self, rows: int, n: int, kk: int, nf: int, populate: bool | int = True) -> None:
        self.rows = rows
        self.layout = LogLayout(n, nf, kk)
        self.buffers = self.layout.allocate(rows, populate)
        self.arrays = tuple(self.layout.view(self.buffers, name) for name in FIELD_NAMES)


#: threads whose sinks write beside a loop right now, and the switch interval before the first
_SWITCH = {"users": 0, "interval": 0.0}
_SWITCH_LOCK = threading.Lock()


def _fast_switch(on: bool) -> None:
    """Shorten CPython's GIL switch interval while any loop's sinks write in a thread (the
    setting is process-wide: counted, restored when the last one finishes)."""
    with _SWITCH_LOCK:
        if on:
            if _SWITCH["users"] == 0:
                _SWITCH["interval"] = sys.getswitchinterval()
                sys.setswitchinterval(SINK_SWITCH_INTERVAL_S)
            _SWITCH["users"] += 1
        else:
            _SWITCH["users"] -= 1
            if _SWITCH["users"] == 0:
                sys.setswitchinterval(_SWITCH["interval"])


class _SinkWriter:
    """Hands the loop's blocks to the sinks: in a thread of their own (``threaded``), one
    block at a time, or in the caller's thread.

    The first error of a sink stops every further write (no sink gets rows after a block
    that some sink failed on, so no file has a gap); at :meth:`finish` every sink is still
    closed, each on its own, and that first error is raised.
    """

    def __init__(self, sinks: dict[int, tuple], views: dict[int, Result], threaded: bool) -> None:
        self.sinks, self.views = sinks, views
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        if threaded:
            # the loop comes back to Python at every yield and must get the GIL back from the
            # sinks' thread: CPython hands it over only every switch interval (5 ms by
            # default, which at ~1000 yields per run cost seconds)
            _fast_switch(True)
            self._thread = threading.Thread(target=self._work, name="rover_mj-sinks", daemon=True)
            self._thread.start()

    def _write(self, ranges: dict[int, tuple[int, int]], base: int = 0) -> None:
        """Rows [a, b) of the run (of fleet k: ``ranges[k]``), the window's row 0 being the
        run's row ``base``."""
        if self.error is not None:
            return
        try:
            for k, (a, b) in ranges.items():
                if b > a:  # the rows written so far, no further
                    log = self.views[k].head(b - base, row0=base)
                    for sink in self.sinks[k]:
                        sink.write_block(log, a - base, b - base)
        except BaseException as exc:  # noqa: BLE001 - kept, raised in the loop's thread
            self.error = exc

    def _work(self) -> None:
        while True:
            task = self._queue.get()
            try:
                if task is None:
                    return
                self._write(*task)
            finally:
                self._queue.task_done()

    def wait(self) -> None:
        """Until the block in flight is written; a sink's error is raised here."""
        if self._thread is not None:
            self._queue.join()
        if self.error is not None:
            raise self.error

    def hand_over(self, ranges: dict[int, tuple[int, int]], base: int = 0) -> None:
        """Give the sinks their next block (waits until the previous one is written); a
        sink's error is raised here, in the loop's thread."""
        self.wait()
        if self._thread is None:
            self._write(ranges, base)
        else:
            self._queue.put((ranges, base))
        if self.error is not None:
            raise self.error

    def finish(self, last: dict[int, tuple[int, int]], events: list, base: int = 0) -> None:
        """The last rows (unless a sink failed) and ``close(events)`` of every sink, in the
        caller's thread, after the block in flight is written; then the first error."""
        if self._thread is not None:
            try:
                self._queue.join()
                self._queue.put(None)
                self._thread.join()
            finally:
                _fast_switch(False)
        self._write(last, base)
        for k in last:
            for sink in self.sinks[k]:
                try:
                    sink.close(events[k])
                except BaseException as exc:  # noqa: BLE001 - every sink is closed first
                    self.error = self.error or exc
        if self.error is not None:
            raise self.error
