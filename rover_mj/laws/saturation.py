"""Actuator saturation on the force vector's norm (paper Eqs. 9-10)."""

from __future__ import annotations

import numpy as np

from ._jit import njit_hot
from .planar import norm2

_ULP_GUARD = 1.0 - 4.0 * np.finfo(np.float64).eps


@njit_hot
def saturate_norm_into(f_desired: np.ndarray, f_max: np.ndarray, out: np.ndarray,
                       saturated: np.ndarray) -> None:
    """In-place form of :func:`saturate_norm`: writes ``out`` (N, 2) and ``saturated`` (N,)."""
    for i in range(f_desired.shape[0]):
        out[i, 0], out[i, 1], saturated[i] = saturate_row(f_desired[i, 0], f_desired[i, 1],
                                                          f_max[i])


@njit_hot
def saturate_row(fx: float, fy: float, f_max: float) -> tuple[float, float, bool]:
    """One force vector: (F_x, F_y, saturated) (Eqs. 9-10)."""
    norm = norm2(fx, fy)
    saturated = norm >= f_max  # |w| >= sigma   (Eq. 10)
    # sat{|F_d|, F_max} u: scale by sigma/|w| when saturated   (Eq. 9);
    # the guard keeps |F| <= sigma despite rounding
    scale = min(1.0, f_max * _ULP_GUARD / norm) if norm > 0.0 else 1.0
    return fx * scale, fy * scale, saturated


#: a rover with a dead actuator is saturated when the dead part withholds more than this
#: fraction of its F_max (docs/faults.md)
DEAD_SAT_FRACTION = 0.01


@njit_hot
def dead_axes_row(fx: float, fy: float, gx: float, gy: float, f_max: float,
                  saturated: bool) -> tuple[float, float, bool]:
    """A saturated force (Eqs. 9-10) through actuators that may be dead: axis gains gx, gy
    (1 alive, 0 dead). Returns the force delivered and whether the rover is saturated: as
    before, or because the dead axis withholds more than DEAD_SAT_FRACTION of F_max."""
    withheld = norm2(fx * (1.0 - gx), fy * (1.0 - gy))
    return fx * gx, fy * gy, saturated or withheld > DEAD_SAT_FRACTION * f_max


@njit_hot
def dead_axes_into(f: np.ndarray, gain: np.ndarray, f_max: np.ndarray,
                   saturated: np.ndarray) -> None:
    """:func:`dead_axes_row` on every row of ``f`` (N, 2) and ``gain`` (N, 2), in place."""
    for i in range(f.shape[0]):
        f[i, 0], f[i, 1], saturated[i] = dead_axes_row(f[i, 0], f[i, 1], gain[i, 0], gain[i, 1],
                                                       f_max[i], saturated[i])


def saturate_norm(f_desired: np.ndarray, f_max: np.ndarray, out: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Saturate planar force vectors on their magnitude (a disc, not a box).

    F = sat{|F_d|, F_max} u,  u = F_d / |F_d|        (Eqs. 9-10)

    Args:
        f_desired: (N, 2) desired forces (N, or N/kg: any unit shared with f_max).
        f_max: (N,) limits, > 0, same unit.
        out: optional (N, 2) array for the result (may be ``f_desired`` itself).

    Returns:
        (f, saturated): (N, 2) available force with |f| <= f_max exactly, and (N,)
        bool, True where |F_d| >= F_max (Eq. 10's ``|w| >= sigma`` branch).
    """
    f_desired = np.ascontiguousarray(f_desired, dtype=np.float64)
    if out is None:
        out = np.empty_like(f_desired)
    saturated = np.empty(f_desired.shape[0], dtype=np.bool_)
    saturate_norm_into(f_desired, np.ascontiguousarray(f_max, dtype=np.float64), out, saturated)
    return out, saturated
