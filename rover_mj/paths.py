"""Where the project's data files live (models/, experiments/)."""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def project_root() -> Path:
    """The source tree's root (the package is installed editable: ``pip install -e .``)."""
    return _PKG.parent


def models_dir() -> Path:
    """The ``models/`` folder with world.xml and rovers/*.xml."""
    return project_root() / "models"


def experiments_dir() -> Path:
    """The ``experiments/`` folder with the shipped scenarios."""
    return project_root() / "experiments"
