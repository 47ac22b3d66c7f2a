"""A bounded run's digest: what its figures and metrics need, in memory bounded by a budget
rather than by the run's length (docs/mission-loop.md, "Bounded runs").

A bounded run (``FleetLoop.drive(bounded=True)``, what ``rover-mj run`` does) keeps no
whole log: the loop writes its rows into a sliding window of a few blocks, and every sink
reads each block as it is handed over. A :class:`Digest` is one of those sinks. It keeps

* the metric series (rover_mj.record.Series: t, the formation error, the commands, the
  phase, each rover's speed, mu, zone and saturation flag) of every row while they fit in
  ``series_bytes``; past that, of every s-th row;
* every field of every s_f-th row for the figures, while they fit in ``log_bytes`` (the
  figures draw at most PLOT_POINTS points a line);
* each rover's smallest clearance to the obstacles, the largest formation error of each
  phase and the count of saturated rows, over every row (exact at any length);
* the run's last row, always.

Each stride is the smallest power of 2 whose rows fit (:class:`Thinned` doubles it as the
run grows), so it follows the run's actual length, not a planned bound, and a digest is the
same whatever its blocks. The paper mission's 98 000 rows: series stride 1 (the metrics are
those of the whole log, bit for bit), figure stride 16.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .record import (
    FIELD_NAMES,
    SERIES_FIELDS,
    LogLayout,
    Result,
    Series,
    phase_maxima,
    speed_of,
)

#: memory for the metric series: 12 MiB is every row of 3 rovers for 127 s at 1 kHz
SERIES_BYTES = 12 << 20
#: memory for the figures' rows (every field): 8 MiB is ~10 500 rows of 3 rovers
LOG_BYTES = 8 << 20


class Thinned:
    """Named arrays that keep every ``stride``-th row of the run that fits in ``capacity``
    rows: the stride starts at 1 and doubles (keeping every other row kept) each time the
    rows would not fit, so it ends as the smallest power of 2 that fits the run's actual
    length. One slot more holds the run's last row (:meth:`add_last`)."""

    def __init__(self, shapes: dict[str, tuple[tuple[int, ...], type]], capacity: int) -> None:
        self.capacity = max(2, int(capacity))
        self.arrays: dict[str, np.ndarray] = {name: np.zeros((self.capacity + 1, *shape), dtype)
                       for name, (shape, dtype) in shapes.items()}
        self.rows = np.zeros(self.capacity + 1, dtype=np.int64)  # their numbers in the run
        self.stride, self.count = 1, 0

    def add(self, run_row: np.ndarray, values: dict[str, np.ndarray]) -> None:
        """Keep the rows of ``values`` (each (k, ...), the run's rows ``run_row`` (k,),
        ascending) that fall on the stride."""
        pick = np.flatnonzero(run_row % self.stride == 0)
        while self.count + pick.size > self.capacity:
            self._halve()
            pick = np.flatnonzero(run_row % self.stride == 0)
        a, b = self.count, self.count + pick.size
        for name, arr in self.arrays.items():
            arr[a:b] = values[name][pick]
        self.rows[a:b] = run_row[pick]
        self.count = b

    def add_last(self, run_row: int, values: dict[str, np.ndarray]) -> None:
        """Row ``run_row`` (values (1, ...)), the run's last, unless it is kept already."""
        if self.count and self.rows[self.count - 1] == run_row:
            return
        i = self.count
        for name, arr in self.arrays.items():
            arr[i] = values[name][0]
        self.rows[i] = run_row
        self.count = i + 1

    def _halve(self) -> None:
        """Double the stride: keep the kept rows that fall on it."""
        self.stride *= 2
        keep = np.flatnonzero(self.rows[:self.count] % self.stride == 0)
        for arr in (*self.arrays.values(), self.rows):
            arr[:keep.size] = arr[keep]
        self.count = int(keep.size)

    def view(self) -> dict[str, np.ndarray]:
        """The kept rows: each name's (count, ...) view."""
        return {name: arr[:self.count] for name, arr in self.arrays.items()}


def series_row_bytes(n: int) -> int:
    """Bytes of one row of the metric series for ``n`` rovers."""
    return 4 * 8 + 4 + n * (8 + 8 + 4 + 1)


class Digest:
    """A sink that keeps a bounded digest of one fleet's run (see the module docstring).

    ``rows``: at most the rows the run will log (an upper bound: a route mission's);
    ``names``, ``zone_names``, ``phase_kinds``: the fleet's Result metadata; ``terrain``
    and ``radius_m`` (N,): for the clearance (None: no obstacles to measure).
    """

    def __init__(self, names: tuple[str, ...], rows: int, zone_names: tuple[str, ...] = (),
                 phase_kinds: dict | None = None, terrain=None, radius_m: np.ndarray | None = None,
                 series_bytes: int = SERIES_BYTES, log_bytes: int = LOG_BYTES) -> None:
        n = len(names)
        self.names, self.zone_names = tuple(names), tuple(zone_names)
        self.phase_kinds = dict(phase_kinds or {})
        empty = Result.empty(self.names, 0)
        log_shapes = {name: (getattr(empty, name).shape[1:], getattr(empty, name).dtype.type)
                      for name in FIELD_NAMES}
        self._log = Thinned(log_shapes, min(rows, log_bytes // LogLayout(n, n - 1, 1).row_bytes))
        series_shapes = {name: log_shapes[name] for name in SERIES_FIELDS}
        series_shapes["speed"] = ((n,), np.float64)
        self._series = Thinned(series_shapes, min(rows, series_bytes // series_row_bytes(n)))
        self._terrain = terrain if terrain is not None and radius_m is not None else None
        self._radius = radius_m
        self._clearance: list | None = None
        self._phase_max: dict = {}  # over every row
        self._saturated_rows = np.zeros(n, dtype=np.int64)
        self._last: dict[str, np.ndarray] | None = None  # the last row seen (copies, (1, ...))
        self._last_row = -1  # its row number in the run

    @property
    def stride(self) -> int:
        """The figures' rows: every stride-th row of the run (so far)."""
        return self._log.stride

    @property
    def series_stride(self) -> int:
        """The metric series: every series_stride-th row of the run (so far)."""
        return self._series.stride

    # -- the sink interface ---------------------------------------------------------------
    def write_block(self, log: Result, start: int, stop: int) -> None:
        """Keep what the digest keeps of rows [start, stop) of ``log``."""
        if stop <= start:
            return
        run_row = log.row0 + np.arange(start, stop)  # the rows' numbers in the run
        block = {name: getattr(log, name)[start:stop] for name in FIELD_NAMES}
        self._log.add(run_row, block)
        self._series.add(run_row, _series_values(block))
        self._phase_max = phase_maxima(block["phase"], block["formation_error"], self._phase_max)
        self._saturated_rows += block["saturated"].sum(axis=0)
        if self._terrain is not None:
            self._merge_clearance(self._terrain.smallest_clearance(block["xy_m"], self._radius),
                                  log, start)
        self._last = {name: arr[-1:].copy() for name, arr in block.items()}
        self._last_row = int(run_row[-1])

    def close(self, events: list | None = None) -> None:  # noqa: ARG002 - sink interface
        """The last row joins the digest if its strides left it out."""
        if self._last is None:
            return
        self._log.add_last(self._last_row, self._last)
        self._series.add_last(self._last_row, _series_values(self._last))
        self._last = None

    def _merge_clearance(self, block: list, log: Result, start: int) -> None:
        """Each rover's smallest clearance so far: the first row of the smallest wins, as in
        one pass over the whole log."""
        if not block:
            return
        found = [(c, obstacle, float(log.t_s[start + j])) for c, obstacle, j in block]
        if self._clearance is None:
            self._clearance = found
        else:
            self._clearance = [new if new[0] < old[0] else old
                               for old, new in zip(self._clearance, found, strict=True)]

    # -- what it kept ---------------------------------------------------------------------
    def result(self) -> Result:
        """The digest as a Result: every ``row_stride``-th row (and the last) of every field,
        with the metric series in ``series`` (events: set by the caller)."""
        rows: dict[str, Any] = self._log.view()
        out = Result(names=self.names, zone_names=self.zone_names,
                     phase_kinds=self.phase_kinds, row_stride=self.stride, **rows)
        s: dict[str, Any] = self._series.view()
        out.series = Series(self.names, **{f: s[f] for f in SERIES_FIELDS}, speed=s["speed"],
                            phase_kinds=out.phase_kinds, stride=self.series_stride,
                            rows=self._last_row + 1, phase_max=self._phase_max,
                            saturated_rows=self._saturated_rows, clearance=self._clearance)
        return out


def _series_values(rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The metric series' values of some rows of every field."""
    return {name: rows[name] for name in SERIES_FIELDS} | {"speed": speed_of(rows["v_m_s"])}
