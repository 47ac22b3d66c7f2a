"""Rover models behind the rover seam (see :mod:`rover_mj.rovers.base`)."""

from __future__ import annotations

from .base import RoverGroup, RoverModel
from .diff_drive import DiffDrive
from .external import ExternalDiffDrive
from .point_mass import PointMass

#: scenario ``model = "..."`` name -> adapter
REGISTRY: dict[str, RoverModel] = {m.name: m for m in (PointMass(), DiffDrive(), ExternalDiffDrive())}


def rover_model(name: str) -> RoverModel:
    """The adapter registered under ``name`` (KeyError if none)."""
    return REGISTRY[name]


__all__ = ["REGISTRY", "RoverGroup", "RoverModel", "rover_model"]
