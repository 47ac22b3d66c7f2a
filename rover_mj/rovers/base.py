"""The rover seam: what every rover model implements.

A rover model is an MJCF file in ``models/rovers/`` plus an adapter class. The
world builder and the plant talk to rovers only through this interface, so
nothing above it assumes slide joints, motors or external-force terrain.

An adapter works on a *group*: all rovers of one model in a world, handled at
once with index arrays (no per-rover Python loop in the hot path).

Life cycle:
1. ``validate(rover, file, key)``: check the scenario's rover entry (mass,
   F_max, model-specific parameters); raise :class:`InputError`.
2. ``configure(spec, prefix, rover)``: after the world builder attached a copy
   of the MJCF under ``prefix``, write the rover's parameters into that copy
   (mass, F_max limits, sizes).
3. ``bind(model, data, prefixes, rovers, dt, g)`` -> :class:`RoverGroup`, which
   resolves names to index arrays once; then, every step:
   ``read_state`` -> ``actuate`` -> ``apply_terrain`` -> ``mj_step`` -> ``after_step``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..errors import InputError
from ..paths import models_dir


class RoverGroup(ABC):
    """All rovers of one model inside one compiled world, as arrays.

    Attributes:
        n: number of rovers in the group.
        mass_kg: (n,) masses the formation layer uses (m_n in the paper).
        f_max_n: (n,) planar force limits F_max (N).
    """

    n: int
    mass_kg: np.ndarray
    f_max_n: np.ndarray
    #: points per rover where the plant samples the terrain map for ``apply_terrain``:
    #: 1 = the controlled point (``xy_m`` of ``read_state``); k > 1 = ``probe_points``
    terrain_probes: int = 1
    #: which compiled step kernel runs this group inside the compiled mission loop
    #: (rover_mj.plant_kernel: 1 = point mass); 0 = none: the loop then returns to Python at
    #: every step and calls ``actuate``/``apply_terrain``/``after_step``/``read_state`` (the
    #: per-step fallback, slower; the behaviour is the same)
    kernel_kind: int = 0
    #: the actuators an ``actuator_dead`` fault may name, in ``set_actuator_dead``'s order
    actuators: tuple[str, ...] = ()

    @abstractmethod
    def read_state(
        self, xy_m: np.ndarray, v_m_s: np.ndarray, heading_rad: np.ndarray
    ) -> None:
        """Write the planar state of the group's rovers into the (n, 2), (n, 2), (n,) outputs.

        ``xy_m`` is the point the formation layer controls, ``v_m_s`` its
        velocity in the world frame and ``heading_rad`` the heading psi (from +X,
        counter-clockwise); at rest a rover keeps its last heading.
        """

    @abstractmethod
    def actuate(self, f_desired_n: np.ndarray, f_out_n: np.ndarray) -> np.ndarray:
        """Turn desired planar forces (n, 2) into actuator commands.

        Writes the force the rover can actually deliver into ``f_out_n`` and
        returns an (n,) bool array: True where the actuators are saturated.
        """

    def probe_points(self, out: np.ndarray) -> None:
        """Write the (n, k, 2) world points where terrain acts (k = ``terrain_probes`` > 1)."""
        raise NotImplementedError

    @abstractmethod
    def apply_terrain(self, mu: np.ndarray, beta_s_per_m: np.ndarray) -> None:
        """Make the terrain act for the next step: Coulomb mu and viscous beta (s/m), (n,)
        at the controlled points, or (n, k) at the ``probe_points`` when k > 1."""

    def kernel(self) -> tuple:
        """The arrays the group's compiled step kernel takes (``kernel_kind`` > 0 only)."""
        raise NotImplementedError

    def set_f_max(self, i: int, f_max_n: float) -> None:
        """Rover i of the group now has F_max = ``f_max_n`` (N): a degraded actuator
        (docs/faults.md). Its compiled kernel reads the same array, in place."""
        self.f_max_n[i] = f_max_n

    def set_actuator_dead(self, i: int, axis: int) -> None:
        """Rover i's actuator ``axis`` (an index into its model's ``actuators``) delivers
        nothing from now on (docs/faults.md); the compiled kernel reads the same array."""
        raise NotImplementedError(f"{type(self).__name__} has no actuator fault")

    def set_grade(self, slope: np.ndarray, cos_t: np.ndarray) -> None:  # noqa: B027
        """The ground's grade under each rover (docs/physics.md, "Slopes"), for a model that
        feels it through the plant (the planar point mass); a model that drives on the world's
        own heightfield under MuJoCo's gravity ignores it (the default)."""

    def after_step(self) -> None:  # noqa: B027 - optional hook, empty by default
        """Hook run right after ``mj_step`` (e.g. exact stops of the stiction law)."""

    # optional: ``yaw_rate() -> (n,)`` rad/s, for a model whose heading is a body's (not the
    # controlled point's velocity direction); the leader then sends it as omega_0

    def tilt_rad(self) -> np.ndarray | None:
        """(n,) angle between each chassis' up axis and the vertical, if the model can tip."""
        return None

    def terrain_force_n(self) -> np.ndarray | None:
        """(n, 2) planar terrain force applied in the last step, if the model knows it."""
        return None


class RoverModel(ABC):
    """A rover model: its MJCF file and how to configure and bind it."""

    #: name used in scenarios (``model = "point_mass"``)
    name: ClassVar[str]
    #: MJCF file name inside ``models/rovers/``
    mjcf_file: ClassVar[str]
    #: names the MJCF must define (checked when the world is built)
    required_names: ClassVar[dict[str, tuple[str, ...]]]
    #: the actuators an ``actuator_dead`` fault may name (docs/faults.md); () = none
    actuators: ClassVar[tuple[str, ...]] = ()

    def mjcf_path(self, rover: Any = None, base_dir: Path | None = None) -> Path:  # noqa: ARG002
        """Path of this model's MJCF file (a model may take it from the scenario's ``rover``,
        relative to ``base_dir``)."""
        return models_dir() / "rovers" / self.mjcf_file

    def names(self, rover: Any) -> dict[str, tuple[str, ...]]:  # noqa: ARG002
        """Names (unprefixed) the model file must define for ``rover`` (``required_names``)."""
        return self.required_names

    def check_names(self, spec: Any, rover: Any, path: str) -> None:
        """Raise InputError if ``spec`` (the model file, before attaching) lacks a name the
        adapter needs for ``rover``."""
        lookup = {"body": spec.body, "joint": spec.joint, "actuator": spec.actuator,
                  "geom": spec.geom, "site": spec.site}
        for kind, names in self.names(rover).items():
            for name in names:
                if lookup[kind](name) is None:
                    raise InputError(path, f"{kind} {name!r}",
                                     f"rover model {self.name!r} needs a {kind} named {name!r}")

    def root_body(self, spec: Any, rover: Any) -> Any:  # noqa: ARG002
        """The body of the model file that is attached once per rover (default: the first)."""
        return next(iter(spec.worldbody.bodies))

    @abstractmethod
    def validate(self, rover: Any, file: str, key: str) -> None:
        """Raise InputError if the scenario's rover entry is unusable for this model."""

    @abstractmethod
    def configure(self, spec: Any, prefix: str, rover: Any) -> None:
        """Write the rover's parameters into its attached copy inside ``spec``."""

    @abstractmethod
    def bind(
        self,
        model: Any,
        data: Any,
        prefixes: Sequence[str],
        rovers: Sequence[Any],
        g_m_s2: float,
    ) -> RoverGroup:
        """Resolve names to index arrays in the compiled world and return the group."""
