"""Imported by the process engine's forkserver: warm it up once for every worker it forks."""

from __future__ import annotations

import signal

from .engine import die_with_parent
from .runner import warm_up

die_with_parent()  # the forkserver dies with the sweep's driver (its parent)
# Ctrl-C on a terminal signals the whole process group: only the driver decides (a
# forkserver killed while it warms up broke the pool's start with a traceback)
signal.signal(signal.SIGINT, signal.SIG_IGN)
warm_up()
