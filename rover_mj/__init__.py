"""rover_mj: a MuJoCo testbed for fleets of planetary rovers keeping formation
over unknown terrain (Ganji, Joshi, Bayard, JGCD 2006, and beyond)."""

from __future__ import annotations

import time as _time
from importlib.metadata import PackageNotFoundError, version

#: when the package was first imported (perf_counter s): the CLI's timing starts here
IMPORTED_AT = _time.perf_counter()

try:
    __version__ = version("rover_mj")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+source"
