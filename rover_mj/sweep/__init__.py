"""Sweeps and Monte Carlo over scenarios (``rover-mj sweep``; docs/sweeps.md).

* :mod:`.spec`: the TOML spec, field paths, distributions, the deterministic mission list;
* :mod:`.runner`: ``run_batch(missions) -> rows``, what a worker runs;
* :mod:`.engine`: serial, local process pool, dask.distributed;
* :mod:`.results`: Parquet parts, resume, ``read_results``;
* :mod:`.summary`: ``summary.md`` and plots; :mod:`.driver`: ties them together.

Importing this package does not import MuJoCo, pyarrow or dask; its modules do as needed.
"""

from __future__ import annotations

__all__ = ["driver", "engine", "results", "runner", "spec", "summary"]
