"""A rover adapter written in plain Python (no numba): the point mass of
rover_mj.rovers.point_mass, with ``kernel_kind = 0``.

The mission loop cannot step it inside compiled code, so it returns to Python at every step
and calls this group's methods (the per-step fallback, docs/mission-loop.md). The arithmetic
is the compiled adapter's, operation for operation, in Python floats: the loop's norm
(rover_mj.laws.planar.norm2: sqrt of the squares, libm's hypot at the extremes), libm's cos,
sin and atan2, so the trajectory must be identical (tests/test_one_loop.py).
"""

from __future__ import annotations

import math

import numpy as np

from rover_mj.laws.planar import norm2
from rover_mj.rovers.point_mass import PointMass, PointMassGroup
from rover_mj.rovers.point_mass_kernels import HEADING_HOLD_SPEED_M_S, REVERSE_HOLD_SPEED_M_S

_GUARD = 1.0 - 4.0 * np.finfo(np.float64).eps  # rover_mj.laws.saturation._ULP_GUARD


def _norm(x: float, y: float) -> float:
    return float(norm2(x, y))  # the compiled kernels' own norm


class PythonPointMassGroup(PointMassGroup):
    """PointMassGroup with every per-step method in plain Python."""

    kernel_kind = 0

    def read_state(self, xy_m, v_m_s, heading_rad) -> None:
        for i in range(self.n):
            vx, vy = float(self._qvel[i, 0]), float(self._qvel[i, 1])
            xy_m[i, 0] = self._offset[i, 0] + self._qpos[i, 0]
            xy_m[i, 1] = self._offset[i, 1] + self._qpos[i, 1]
            v_m_s[i, 0], v_m_s[i, 1] = vx, vy
            speed = _norm(vx, vy)
            h = float(self._heading[i])
            forward = vx * math.cos(h) + vy * math.sin(h) > 0.0
            if speed > HEADING_HOLD_SPEED_M_S and (forward or speed > REVERSE_HOLD_SPEED_M_S):
                self._heading[i] = math.atan2(vy, vx)  # Eq. 5
            heading_rad[i] = self._heading[i]

    def actuate(self, f_desired_n, f_out_n):
        for i in range(self.n):
            fx, fy, fmax = float(f_desired_n[i, 0]), float(f_desired_n[i, 1]), float(self.f_max_n[i])
            norm = _norm(fx, fy)
            self._saturated[i] = norm >= fmax  # Eq. 10
            scale = min(1.0, fmax * _GUARD / norm) if norm > 0.0 else 1.0  # Eq. 9
            f_out_n[i, 0], f_out_n[i, 1] = fx * scale, fy * scale
        self._ctrl[...] = f_out_n
        return self._saturated

    def apply_terrain(self, mu, beta_s_per_m) -> None:
        dt = self.dt
        for i in range(self.n):
            vx, vy = float(self._qvel[i, 0]), float(self._qvel[i, 1])
            m_g, mx, my = float(self._m_g[i]), float(self._m_eff[i, 0]), float(self._m_eff[i, 1])
            qx = vx + dt * float(self._ctrl[i, 0]) / mx
            qy = vy + dt * float(self._ctrl[i, 1]) / my
            coulomb = float(mu[i]) * m_g
            speed = _norm(qx, qy)
            if speed * mx <= dt * coulomb:
                self._stop[i] = True
                fcx, fcy = -mx / dt * qx, -my / dt * qy
                fvx = fvy = 0.0
            else:
                self._stop[i] = False
                fcx, fcy = -coulomb * qx / speed, -coulomb * qy / speed
                kx = dt * float(beta_s_per_m[i]) * m_g / mx
                ky = dt * float(beta_s_per_m[i]) * m_g / my
                fvx = -mx / dt * (kx / (1.0 + kx)) * (qx + dt * fcx / mx)
                fvy = -my / dt * (ky / (1.0 + ky)) * (qy + dt * fcy / my)
            self._f_terrain[i, 0], self._f_terrain[i, 1] = fvx + fcx, fvy + fcy
            self._qfrc[i, 0], self._qfrc[i, 1] = self._f_terrain[i, 0], self._f_terrain[i, 1]

    def after_step(self) -> None:
        for i in range(self.n):
            if self._stop[i]:
                self._qvel[i, 0] = 0.0
                self._qvel[i, 1] = 0.0


class PythonPointMass(PointMass):
    """The point-mass model file with the plain-Python group."""

    name = "python_point_mass"

    def bind(self, model, data, prefixes, rovers, g_m_s2) -> PythonPointMassGroup:
        return PythonPointMassGroup(model, data, prefixes, rovers, g_m_s2)
