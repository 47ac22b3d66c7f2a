"""Imported by the process engine's forkserver: warm it up once for every worker it forks."""

from __future__ import annotations

from .engine import die_with_parent
from .runner import warm_up

die_with_parent()  # the forkserver dies with the sweep's driver (its parent)
warm_up()
