"""Actuator saturation on the force vector's norm (paper Eqs. 9-10)."""

from __future__ import annotations

import numpy as np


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
    # scale = sigma / |w| on the saturated branch, 1 otherwise   (Eq. 9)
    scale = np.divide(f_max, norm, out=np.ones_like(norm), where=saturated & (norm > 0.0))
    # Guard the last ulp: sigma/|w| * w can exceed sigma by one rounding step.
    scale *= np.where(saturated, 1.0 - 4.0 * np.finfo(float).eps, 1.0)
    if out is None:
        out = np.empty_like(f_desired)
    np.multiply(f_desired, scale[:, None], out=out)
    return out, saturated
