"""A two-wheel differential-drive rover with a front caster behind the rover seam.

MJCF: ``models/rovers/diff_drive.xml`` (names listed in its header comment): a chassis on
a free joint, two sphere-collision wheels on hinges with torque motors, a frictionless
caster. See ``docs/wheeled-notes.md`` (WHEELED-NOTES) for the trial findings behind the choices.

The control law, the actuator map, clipping and terrain live in :mod:`.wheeled` (shared
with the adapter of a user's own MJCF); this module writes the scenario's parameters
(mass, wheel radius, track, CoM offset, F_max) into each attached copy and resolves the
model's names. Because M_v > M (wheel spin inertia), a command of F_max straight ahead is
clipped: the rover accelerates at F_max / M_v, a little less than the point mass.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from ..errors import InputError
from .base import RoverModel
from .wheeled import WHEELS, WheeledGroup, WheelLayout, wheel_geometry

#: wheel mass as a fraction of the rover's total mass (each wheel)
WHEEL_MASS_FRACTION = 0.05
#: caster sphere radius (m), at most half the wheel radius
CASTER_RADIUS_M = 0.03
#: caster position ahead of the axle, as a fraction of the hull half-length (radius_m)
CASTER_X_FRACTION = 0.9
#: hull box half-height (m) and lateral clearance to the wheels (m)
HULL_HALF_HEIGHT_M = 0.05
HULL_WHEEL_CLEARANCE_M = 0.07
class DiffDrive(RoverModel):
    """Adapter of ``models/rovers/diff_drive.xml``."""

    name = "diff_drive"
    actuators = WHEELS  # an actuator_dead fault names a wheel
    mjcf_file = "diff_drive.xml"
    required_names = {
        "body": ("chassis", "left_wheel", "right_wheel"),
        "joint": ("root", "left_spin", "right_spin"),
        "actuator": ("left_motor", "right_motor"),
        "geom": ("hull", "caster", "left_tire", "right_tire"),
    }

    def validate(self, rover: Any, file: str, key: str) -> None:
        who = f"rover model 'diff_drive' ({rover.name!r})"
        for field in ("mass_kg", "f_max_n", "radius_m", "wheel_radius_m", "track_m", "lookahead_m"):
            value = float(getattr(rover, field))
            if not np.isfinite(value) or value <= 0.0:
                raise InputError(file, f"{key}.{field}", f"{who}: must be a finite number > 0, "
                                 f"got {value!r}")
        c = float(rover.com_offset_m)
        if not np.isfinite(c) or c <= 0.0:
            raise InputError(file, f"{key}.com_offset_m",
                             f"{who}: the centre of mass must be ahead of the axle (> 0), got {c!r}; "
                             "behind it the rover is yaw-unstable driving forward")
        caster_x = CASTER_X_FRACTION * float(rover.radius_m)
        if not c < caster_x:
            raise InputError(file, f"{key}.com_offset_m",
                             f"{who}: the centre of mass ({c} m) must lie between the axle and the "
                             f"caster ({caster_x:.3g} m = {CASTER_X_FRACTION} radius_m)")
        if not float(rover.track_m) / 2.0 > HULL_WHEEL_CLEARANCE_M:
            raise InputError(file, f"{key}.track_m",
                             f"{who}: track must exceed {2 * HULL_WHEEL_CLEARANCE_M} m, "
                             f"got {rover.track_m}")

    def configure(self, spec: Any, prefix: str, rover: Any) -> None:
        m = float(rover.mass_kg)
        r = float(rover.wheel_radius_m)
        b = 0.5 * float(rover.track_m)
        c = float(rover.com_offset_m)
        hx = float(rover.radius_m)
        hy = b - HULL_WHEEL_CLEARANCE_M
        hz = HULL_HALF_HEIGHT_M
        m_w = WHEEL_MASS_FRACTION * m
        m_ch = m - 2.0 * m_w
        body = spec.body(prefix + "chassis")
        body.pos = [body.pos[0], body.pos[1], r]
        h = math.radians(float(rover.start_heading_deg))
        body.quat = [math.cos(h / 2), 0.0, 0.0, math.sin(h / 2)]
        body.mass = m_ch
        body.ipos = [c * m / m_ch, 0.0, 0.0]  # total CoM c ahead of the axle (wheels at x = 0)
        body.inertia = [m_ch * (4 * hy * hy + 4 * hz * hz) / 12, m_ch * (4 * hx * hx + 4 * hz * hz) / 12,
                        m_ch * (4 * hx * hx + 4 * hy * hy) / 12]
        hull = spec.geom(prefix + "hull")
        hull.size = [hx, hy, hz]
        hull.pos = [0.0, 0.0, hz]
        rc = min(CASTER_RADIUS_M, 0.5 * r)
        caster = spec.geom(prefix + "caster")
        caster.size = [rc, 0.0, 0.0]
        caster.pos = [CASTER_X_FRACTION * hx, 0.0, -(r - rc)]
        for side, y in (("left", b), ("right", -b)):
            wheel = spec.body(prefix + f"{side}_wheel")
            wheel.pos = [0.0, y, 0.0]
            wheel.mass = m_w
            i_axis = 0.5 * m_w * r * r  # solid disc
            wheel.inertia = [0.5 * i_axis, i_axis, 0.5 * i_axis]
            spec.geom(prefix + f"{side}_tire").size = [r, 0.0, 0.0]
            tau = 0.5 * float(rover.f_max_n) * r  # straight ahead: 2 tau / r = F_max
            act = spec.actuator(prefix + f"{side}_motor")
            act.ctrlrange = [-tau, tau]
            act.forcerange = [-tau, tau]

    def bind(self, model: Any, data: Any, prefixes: Sequence[str], rovers: Sequence[Any],
             g_m_s2: float) -> WheeledGroup:
        return WheeledGroup(model, data, layout_of(model, data, prefixes, str(self.mjcf_path())),
                            rovers, g_m_s2, str(self.mjcf_path()), self.name)


def layout_of(model: Any, data: Any, prefixes: Sequence[str], mjcf: str) -> WheelLayout:
    """Resolve the names of ``diff_drive.xml`` (under each prefix) into a :class:`WheelLayout`."""
    mujoco.mj_forward(model, data)
    n = len(prefixes)
    root = np.array([model.joint(p + "root").id for p in prefixes], dtype=np.int64)
    chassis = np.array([model.body(p + "chassis").id for p in prefixes], dtype=np.int64)
    dofs = np.empty((n, 2), dtype=np.int64)
    act = np.empty((n, 2), dtype=np.int64)
    r, b, axle, sign = np.empty(n), np.empty(n), np.empty((n, 2)), np.empty((n, 2))
    for i, p in enumerate(prefixes):
        joints = (model.joint(p + "right_spin").id, model.joint(p + "left_spin").id)
        dofs[i] = model.jnt_dofadr[list(joints)]
        act[i] = (model.actuator(p + "right_motor").id, model.actuator(p + "left_motor").id)
        r[i] = model.geom(p + "right_tire").size[0]
        wheels = (model.body(p + "right_wheel").id, model.body(p + "left_wheel").id)
        try:
            axle[i], b[i], sign[i] = wheel_geometry(model, data, int(chassis[i]), wheels, joints)
        except ValueError as exc:
            raise InputError(mjcf, f"body {p}chassis", f"rover model 'diff_drive': {exc}") from None
    return WheelLayout(root, chassis, dofs, act, r, b, axle, sign)
