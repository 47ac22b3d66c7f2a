"""Fleet coordination (paper Sec. VI): saturation signals and the leader's speed regulator.

Pure logic over fleet arrays (no mujoco). See docs/coordination.md for the rules:

* A rover's **saturation signal** turns on when it has been *drive-limited* (its
  actuator saturated, the force pointing forward along its heading, the rover
  behind its slot) continuously for its delay tau_n; while on it carries the
  rover's current measured speed; it turns off once the rover has been free of
  drive-limited saturation continuously for ``hold_s``.
* The **speed regulator** scales the mission's speed and turn rate by one factor
  lambda (Eqs. 69-71: the turn radius is kept), the most limiting of the active
  reports: lambda* = min_n v_bar_n / v_nd_n, capped at 1, where v_nd_n is the
  slot's mission speed. Each report's ratio follows a falling report at once and
  a rising one only slowly (a rover that leaves a patch still saturated and speeds
  up to catch up must not drag the leader faster). lambda drops to lambda* at once and
  rises towards it at ``restore_per_s``.
"""

from __future__ import annotations

import math

import numpy as np

from .laws._jit import njit, njit_hot, njit_inline
from .laws.planar import norm2, norm2_array


@njit
def signal_update(start_ok: np.ndarray, keep_ok: np.ndarray, speed: np.ndarray,
                  tau_s: np.ndarray, hold_s: float, dt: float, sat_time: np.ndarray,
                  free_time: np.ndarray, on: np.ndarray, report_speed: np.ndarray) -> None:
    """Advance every rover's saturation signal by one step (all arrays (N,), in place).

    ``start_ok``: drive-limited and steady (counts towards tau_n); ``keep_ok``:
    drive-limited (keeps a signal that is on from clearing).
    """
    for i in range(on.shape[0]):
        _signal_row(i, start_ok[i], keep_ok[i], speed, tau_s, hold_s, dt, sat_time, free_time,
                    on, report_speed)


@njit_hot
def _signal_row(i: int, start_ok: bool, keep_ok: bool, speed: np.ndarray, tau_s: np.ndarray,
                hold_s: float, dt: float, sat_time: np.ndarray, free_time: np.ndarray,
                on: np.ndarray, report_speed: np.ndarray, hold_report: bool = False) -> None:
    """Rover i's signal (see :func:`signal_update`). With ``hold_report`` (the leader's own
    signal) the report keeps the last drive-limited speed while the signal holds, instead
    of the speed measured then (docs/slopes.md, "The leader's own report")."""
    sat_time[i] = sat_time[i] + dt if start_ok else 0.0
    free_time[i] = 0.0 if keep_ok else free_time[i] + dt
    if not on[i] and start_ok and sat_time[i] >= tau_s[i] - 1e-12:
        on[i] = True  # saturation held for tau_n: report   (Sec. VI.B)
    elif on[i] and free_time[i] >= hold_s - 1e-12:
        on[i] = False  # free for the hold time: clear
    if not on[i]:
        report_speed[i] = 0.0
    elif keep_ok or not hold_report:
        report_speed[i] = speed[i]  # the speed it measures while saturated (Sec. VI.B)


def slot_mission_speed(v0: float, omega0: float, q_n: np.ndarray, q_s: np.ndarray) -> np.ndarray:
    """|v_nd| = sqrt((v0 + omega0 Q_N)^2 + (omega0 Q_S)^2) per slot (m/s), as the loop
    computes it (rover_mj.laws.planar)."""
    return norm2_array(v0 + omega0 * q_n, omega0 * q_s)


#: rate at which a report's latched ratio may follow a rising report (1/s)
LATCH_RISE_PER_S = 0.05
#: the regulator skips slots slower than this (m/s): their ratio is meaningless
MIN_SLOT_SPEED_M_S = 0.05
#: a report ratio below this says the terrain is impassable (the fleet stops)
IMPASSABLE_LAMBDA = 0.02


@njit_inline
def regulator_kernel(reports_on: np.ndarray, report_speed: np.ndarray, slot_speed: np.ndarray,
                     min_slot_speed: float, latched: np.ndarray, active: np.ndarray, lam: float,
                     restore_per_s: float, dt: float, enabled: bool) -> float:
    """One step of the regulator; updates ``latched``/``active`` (N,) in place, returns lambda."""
    target = 1.0
    for i in range(latched.shape[0]):
        usable = enabled and reports_on[i] and slot_speed[i] > min_slot_speed
        if usable:
            ratio = report_speed[i] / slot_speed[i]  # v_bar_n / v_nd_n   (Eqs. 69-70)
            if not active[i]:
                latched[i] = ratio  # a new report episode
            else:
                # follows a falling report at once, a rising one only slowly: a rover that
                # speeds up to catch up cannot drag the leader faster (the runaway trap),
                # yet a report that began while its rover was still accelerating settles
                latched[i] = min(ratio, latched[i] + LATCH_RISE_PER_S * dt)
            target = min(target, latched[i])
        else:
            latched[i] = np.inf
        active[i] = usable
    target = max(target, 0.0)
    if target < lam:
        return target  # a lower lambda applies at once
    return min(target, lam + restore_per_s * dt)  # restored at a bounded rate


#: a rover speeding up faster than this is in a start-up transient, not a report (m/s^2)
STARTUP_ACCEL_M_S2 = 0.05


@njit_inline
def flags_kernel(saturated: np.ndarray, force: np.ndarray, heading: np.ndarray,
                 speed: np.ndarray, speed_prev: np.ndarray, e: np.ndarray, e_dot: np.ndarray,
                 v_cmd: float,
                 tau_s: np.ndarray, hold_s: float, dt: float, sat_time: np.ndarray,
                 free_time: np.ndarray, signal_on: np.ndarray, report_speed: np.ndarray,
                 tol_m: float, tol_m_s: float, inform_hold_s: float, inform_time: np.ndarray,
                 inform: np.ndarray) -> bool:
    """Saturation signals of all N rovers and in-formation flags of the F followers, in place.

    Drive-limited: saturated, force forward (cos(F, s) > 0.5), behind the target
    (followers: e_n . s_n > 0; the leader: slower than its command v_cmd). A signal
    starts only from drive-limited saturation while not speeding up (a start-up
    transient is not a report); once on, any drive-limited saturation keeps it.
    ``speed_prev`` (N,) holds the previous step's speeds and is updated. Returns True
    when any signal or flag changed.
    """
    changed = False
    for i in range(saturated.shape[0]):
        drive = False
        if saturated[i]:  # (unsaturated, nothing else counts: no cos, sin, hypot)
            c, s = math.cos(heading[i]), math.sin(heading[i])
            fx, fy = force[i, 0], force[i, 1]
            forward = fx * c + fy * s > 0.5 * norm2(fx, fy)
            if i == 0:
                behind = speed[0] < v_cmd
            else:
                behind = e[i - 1, 0] * c + e[i - 1, 1] * s > 0.0
            drive = forward and behind
        steady = (speed[i] - speed_prev[i]) / dt < STARTUP_ACCEL_M_S2
        speed_prev[i] = speed[i]
        before = signal_on[i]
        _signal_row(i, drive and steady, drive, speed, tau_s, hold_s, dt, sat_time, free_time,
                    signal_on, report_speed, i == 0)
        changed = changed or before != signal_on[i]
    for f in range(inform.shape[0]):
        ok = (norm2(e[f, 0], e[f, 1]) < tol_m) and (norm2(e_dot[f, 0], e_dot[f, 1]) < tol_m_s)
        inform_time[f] = inform_time[f] + dt if ok else 0.0
        now = inform_time[f] >= inform_hold_s - 1e-12
        changed = changed or now != inform[f]
        inform[f] = now
    return changed


__all__ = ["flags_kernel", "regulator_kernel", "signal_update",
           "slot_mission_speed"]
