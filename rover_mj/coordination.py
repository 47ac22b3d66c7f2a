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
  slot's mission speed. Each report's ratio is latched at its minimum over the
  report's episode (a rover that leaves a patch still saturated and speeds up to
  catch up must not drag the leader faster). lambda drops to lambda* at once and
  rises towards it at ``restore_per_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .laws._jit import njit


@njit
def signal_update(drive_limited: np.ndarray, speed: np.ndarray, tau_s: np.ndarray, hold_s: float,
                  dt: float, sat_time: np.ndarray, free_time: np.ndarray, on: np.ndarray,
                  report_speed: np.ndarray) -> None:
    """Advance every rover's saturation signal by one step (all arrays (N,), in place)."""
    for i in range(on.shape[0]):
        if drive_limited[i]:
            sat_time[i] += dt
            free_time[i] = 0.0
        else:
            sat_time[i] = 0.0
            free_time[i] += dt
        if not on[i] and drive_limited[i] and sat_time[i] >= tau_s[i] - 1e-12:
            on[i] = True  # saturation held for tau_n: report   (Sec. VI.B)
        elif on[i] and free_time[i] >= hold_s - 1e-12:
            on[i] = False  # free for the hold time: clear
        report_speed[i] = speed[i] if on[i] else 0.0


def drive_limited(saturated: np.ndarray, force: np.ndarray, heading_rad: np.ndarray,
                  behind: np.ndarray, forward_cos: float = 0.5) -> np.ndarray:
    """Saturated, pushing forward (cos(force, heading) > forward_cos) and behind its target, (N,)."""
    fx, fy = force[:, 0], force[:, 1]
    along = fx * np.cos(heading_rad) + fy * np.sin(heading_rad)
    return saturated & (along > forward_cos * np.hypot(fx, fy)) & behind


def slot_mission_speed(v0: float, omega0: float, q_n: np.ndarray, q_s: np.ndarray) -> np.ndarray:
    """|v_nd| = sqrt((v0 + omega0 Q_N)^2 + (omega0 Q_S)^2) per slot (m/s)."""
    return np.hypot(v0 + omega0 * q_n, omega0 * q_s)


@dataclass
class SpeedRegulator:
    """The leader's formation-speed regulator (Eqs. 68-71 as one scale factor lambda)."""

    n_rovers: int
    restore_per_s: float = 0.5  # rate at which lambda returns towards 1 (1/s)
    min_slot_speed_m_s: float = 0.05  # slots slower than this are skipped (no ratio)
    impassable_lambda: float = 0.02  # lambda* below this: the terrain is impassable

    def __post_init__(self) -> None:
        self.lam = 1.0
        self.latched = np.full(self.n_rovers, np.inf)  # per-rover ratio, min over its episode
        self.active = np.zeros(self.n_rovers, dtype=bool)

    def reset(self) -> None:
        """Forget every report (rendezvous, formation switches: no adaptation)."""
        self.latched[:] = np.inf
        self.active[:] = False

    def update(self, reports_on: np.ndarray, report_speed: np.ndarray, slot_speed: np.ndarray,
               dt: float, enabled: bool = True) -> float:
        """One step: active reports (N,) with speeds, slot mission speeds (N,) -> lambda."""
        if not enabled:
            self.reset()
            target = 1.0
        else:
            usable = reports_on & (slot_speed > self.min_slot_speed_m_s)
            ratio = np.divide(report_speed, slot_speed, out=np.full(self.n_rovers, np.inf),
                              where=usable)
            started = usable & ~self.active
            self.latched[started] = np.inf
            self.active = usable
            self.latched = np.where(usable, np.minimum(self.latched, ratio), np.inf)
            target = min(1.0, float(self.latched.min())) if usable.any() else 1.0
            target = max(target, 0.0)
        if target < self.lam:
            self.lam = target  # a lower lambda applies at once
        else:
            self.lam = min(target, self.lam + self.restore_per_s * dt)
        return self.lam

    @property
    def impassable(self) -> bool:
        """True when the most limiting report says the fleet cannot move."""
        return bool(self.active.any()) and float(self.latched.min()) < self.impassable_lambda

    def limiting(self) -> int:
        """Index of the most limiting rover (-1 if none)."""
        return int(np.argmin(self.latched)) if self.active.any() else -1


def in_formation(e: np.ndarray, e_dot: np.ndarray, tol_m: float, tol_m_s: float) -> np.ndarray:
    """(F,) True where |e_n| < tol_m and |e_n-dot| < tol_m_s."""
    return (np.hypot(e[:, 0], e[:, 1]) < tol_m) & (np.hypot(e_dot[:, 0], e_dot[:, 1]) < tol_m_s)


__all__ = ["SpeedRegulator", "drive_limited", "in_formation", "signal_update",
           "slot_mission_speed"]
