"""Actuator saturation on the force vector's norm (paper Eqs. 9-10)."""

from __future__ import annotations

import numpy as np

_TINY = 1e-300
_ULP_GUARD = 1.0 - 4.0 * np.finfo(float).eps


def saturate_norm(
    f_desired: np.ndarray, f_max: np.ndarray, out: np.ndarray | None = None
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
    norm = np.hypot(f_desired[:, 0], f_desired[:, 1])
    saturated = norm >= f_max  # |w| >= sigma   (Eq. 10)
    # scale = min(1, sigma / |w|); the guard keeps |F| <= sigma despite rounding   (Eq. 9)
    scale = np.minimum(1.0, (f_max * _ULP_GUARD) / (norm + _TINY))
    if out is None:
        out = np.empty_like(f_desired)
    np.multiply(f_desired, scale[:, None], out=out)
    return out, saturated
