"""rover_mj: a MuJoCo testbed for fleets of planetary rovers keeping formation
over unknown terrain (Ganji, Joshi, Bayard, JGCD 2006, and beyond)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rover_mj")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+source"
