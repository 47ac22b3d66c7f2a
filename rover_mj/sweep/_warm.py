"""Imported by the process engine's forkserver: warm it up once for every worker it forks."""

from __future__ import annotations

from .runner import warm_up

warm_up()
