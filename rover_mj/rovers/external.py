"""A user's own two-wheel differential-drive MJCF behind the rover seam.

``model = "external_diff_drive"`` with a ``[rovers.external]`` table naming the file and,
where they differ from MuJoCo's ``model/car/car.xml``, the chassis body, the two wheel
hinges and the two actuators. The file is not ours and is used as it is: its mass, wheel
radius (the wheel body's first sphere/cylinder/ellipsoid geom), track, CoM and actuator
style (direct wheel motors or tendon "forward"/"turn" motors, any plain motor) come from it;
the scenario's ``mass_kg`` must agree with the file's (rover_mj does not rescale someone
else's model) and its ``f_max_n`` must be within what the actuators deliver.

Terrain adds to the file's own wheel-joint friction loss and damping (kept as a base).
What the adapter changes in its attached copy, and nothing else: the pose (start position
and heading), the collision bits (every colliding geom touches the ground and obstacles, never
another rover: contype 4, conaffinity 0, as rover_mj's own wheels) and the friction-loss
solver parameters of the two wheel hinges (stiff stiction for the terrain's rolling
resistance, as in diff_drive.xml). The law, clipping and terrain are :mod:`.wheeled`'s.
Only the chassis subtree is attached: the file's floor, lights and other world bodies stay out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, cast

import mujoco
import numpy as np

from ..errors import InputError
from .base import RoverModel
from .wheeled import WHEELS, WheeledGroup, WheelLayout, wheel_geometry

#: wheel hinge friction-loss solver parameters written into the attached copy
SOLREF_FRICTION = (0.004, 1.0)
SOLIMP_FRICTION = (0.999, 0.9999, 0.001, 0.5, 2.0)
#: the scenario's mass_kg must match the file's within this fraction
MASS_RTOL = 0.01
_WHEEL_GEOMS = tuple(int(t) for t in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CYLINDER,
                                         mujoco.mjtGeom.mjGEOM_ELLIPSOID))


def _resolve(rover: Any, base_dir: Path | None) -> Path:
    p = Path(rover.external.file).expanduser()
    return p if p.is_absolute() or base_dir is None else base_dir / p


class ExternalDiffDrive(RoverModel):
    """Adapter of a user-supplied two-wheel differential-drive MJCF (car.xml style by default)."""

    name = "external_diff_drive"
    actuators = WHEELS  # an actuator_dead fault names a wheel
    mjcf_file = ""  # no file of ours: the scenario names it
    required_names: ClassVar[dict[str, tuple[str, ...]]] = {}  # per rover: see names()

    def mjcf_path(self, rover: Any = None, base_dir: Path | None = None) -> Path:
        if rover is None:
            raise ValueError("external_diff_drive: the MJCF path comes from the scenario's rover")
        return _resolve(rover, base_dir)

    def names(self, rover: Any) -> dict[str, tuple[str, ...]]:
        """Names the user's file must define (no prefix), from the rover's ``external`` table."""
        ext = rover.external
        return {"body": (ext.body,), "joint": (ext.right_joint, ext.left_joint),
                "actuator": tuple(ext.actuators)}

    def validate(self, rover: Any, file: str, key: str) -> None:
        who = f"rover model 'external_diff_drive' ({rover.name!r})"
        if not rover.external.file:
            raise InputError(file, f"{key}.external.file", f"{who}: the path of the MJCF is required")
        if len(rover.external.actuators) != 2:
            raise InputError(file, f"{key}.external.actuators", f"{who}: exactly two actuators")
        for field in ("f_max_n", "lookahead_m"):
            value = float(getattr(rover, field))
            if not np.isfinite(value) or value <= 0.0:
                raise InputError(file, f"{key}.{field}", f"{who}: must be a finite number > 0, "
                                 f"got {value!r}")
        base = Path(file).parent if file not in ("", "<dict>") else Path.cwd()
        path = _resolve(rover, base)
        if not path.is_file():
            raise InputError(file, f"{key}.external.file", f"{who}: no such file: {path}")
        # bind it alone once: every check of the real bind (names, geometry, CoM, actuators,
        # torque limits) runs now, before anything is built
        try:
            spec = mujoco.MjSpec.from_file(str(path))
        except Exception as exc:  # noqa: BLE001 - MuJoCo raises ValueError with its message
            raise InputError(str(path), "", f"{who}: the model does not load: {exc}") from None
        self.check_names(spec, rover, str(path))
        try:
            model = spec.compile()
        except Exception as exc:  # noqa: BLE001
            raise InputError(str(path), "", f"{who}: the model does not compile: {exc}") from None
        data = mujoco.MjData(model)
        group = self.bind(model, data, [""], [rover], 3.7, str(path))
        m_file = float(group.mass_kg[0])
        if abs(float(rover.mass_kg) - m_file) > MASS_RTOL * m_file:
            raise InputError(file, f"{key}.mass_kg",
                             f"{who}: the model {path.name} has a mass of {m_file:.6g} kg; set "
                             f"mass_kg = {m_file:.6g} (a user's model is not rescaled)")

    def check_names(self, spec: Any, rover: Any, path: str) -> None:
        """Every name the rover's ``external`` table gives exists in ``spec``; the body has a
        free joint."""
        try:
            super().check_names(spec, rover, path)
        except InputError as exc:
            raise InputError(exc.file, exc.key, f"{exc.message} (set it in [rovers.external])") from None
        body = spec.body(rover.external.body)
        inside = {j.name for j in body.find_all(mujoco.mjtObj.mjOBJ_JOINT)}
        for name in (rover.external.right_joint, rover.external.left_joint):
            if name not in inside:
                raise InputError(path, f"joint {name!r}",
                                 f"rover model 'external_diff_drive': the wheel joint {name!r} is "
                                 f"not inside the chassis body {rover.external.body!r}")
        joint = body.first_joint()
        if joint is None or joint.type != mujoco.mjtJoint.mjJNT_FREE:
            raise InputError(path, f"body {rover.external.body!r}",
                             "rover model 'external_diff_drive': the chassis needs a free joint")

    def root_body(self, spec: Any, rover: Any) -> Any:
        """The body of the user's file that the world builder attaches."""
        return spec.body(rover.external.body)

    def configure(self, spec: Any, prefix: str, rover: Any) -> None:
        ext = rover.external
        body = spec.body(prefix + ext.body)
        h = math.radians(float(rover.start_heading_deg))
        body.pos = [0.0, 0.0, body.pos[2]]  # the frame it is attached to holds the start xy
        body.quat = [math.cos(h / 2), 0.0, 0.0, math.sin(h / 2)]
        for geom in body.find_all(mujoco.mjtObj.mjOBJ_GEOM):
            if geom.contype or geom.conaffinity:
                geom.contype, geom.conaffinity = 4, 0  # ground + obstacles, never another rover
        for name in (ext.right_joint, ext.left_joint):
            joint = spec.joint(prefix + name)
            joint.solref_friction = list(SOLREF_FRICTION)
            joint.solimp_friction = list(SOLIMP_FRICTION)

    def bind(self, model: Any, data: Any, prefixes: Sequence[str], rovers: Sequence[Any],
             g_m_s2: float, mjcf: str = "") -> WheeledGroup:
        mujoco.mj_forward(model, data)
        n = len(prefixes)
        root, chassis = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        dofs, act = np.empty((n, 2), dtype=np.int64), np.empty((n, 2), dtype=np.int64)
        r, b, axle, sign = np.empty(n), np.empty(n), np.empty((n, 2)), np.empty((n, 2))
        for i, (p, rv) in enumerate(zip(prefixes, rovers, strict=True)):
            ext = rv.external
            where = mjcf or str(ext.file)
            who = f"rover model 'external_diff_drive' ({rv.name!r})"
            chassis[i] = model.body(p + ext.body).id
            root[i] = model.body_jntadr[chassis[i]]
            joints = (model.joint(p + ext.right_joint).id, model.joint(p + ext.left_joint).id)
            for j, name in zip(joints, (ext.right_joint, ext.left_joint), strict=True):
                if int(model.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE):
                    raise InputError(where, f"joint {name!r}", f"{who}: a wheel joint must be a hinge")
            dofs[i] = model.jnt_dofadr[list(joints)]
            act[i] = [model.actuator(p + a).id for a in ext.actuators]
            wheels = cast("tuple[int, int]", tuple(int(model.jnt_bodyid[j]) for j in joints))
            radii = []
            for j, w in zip((ext.right_joint, ext.left_joint), wheels, strict=True):
                geoms = [g for g in range(model.body_geomadr[w], model.body_geomadr[w]
                                          + model.body_geomnum[w])
                         if int(model.geom_type[g]) in _WHEEL_GEOMS]
                if not geoms:
                    raise InputError(where, f"joint {j!r}", f"{who}: the wheel body of {j!r} has no "
                                     "sphere, cylinder or ellipsoid geom to take its radius from")
                radii.append(float(model.geom_size[geoms[0], 0]))
            if not min(radii) > 0 or abs(radii[0] - radii[1]) > 1e-9 * max(radii):
                raise InputError(where, "wheel radius", f"{who}: wheel radii must be equal and > 0, "
                                 f"got {radii}")
            r[i] = radii[0]
            try:
                axle[i], b[i], sign[i] = wheel_geometry(model, data, int(chassis[i]), wheels, joints)
            except ValueError as exc:
                raise InputError(where, f"body {ext.body!r}", f"{who}: {exc}") from None
        layout = WheelLayout(root, chassis, dofs, act, r, b, axle, sign)
        return WheeledGroup(model, data, layout, rovers, g_m_s2, mjcf or "<model>", self.name)
