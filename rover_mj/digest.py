"""A bounded run's digest: what its figures and metrics need, in memory bounded by a budget
rather than by the run's length (docs/mission-loop.md, "Bounded runs").

A bounded run (``FleetLoop.drive(bounded=True)``, what ``rover-mj run`` does) keeps no
whole log: the loop writes its rows into a sliding window of a few blocks, and every sink
reads each block as it is handed over. A :class:`Digest` is one of those sinks. It keeps

* the metric series (rover_mj.record.Series: t, the formation error, the commands, the
  phase, each rover's speed, mu, zone and saturation flag) of every row while they fit in
  ``series_bytes``; past that, of every s-th row (s the smallest that fits);
* every field of every s_f-th row for the figures, s_f the smallest stride whose rows fit in
  ``log_bytes`` (the figures draw at most PLOT_POINTS points a line);
* each rover's smallest clearance to the obstacles over every row (exact at any length);
* the run's last row, always.

The strides are chosen from the run's planned rows before it starts, so a run's digest is
the same whatever its blocks. With stride 1 (the paper mission's 98 000 rows: series
stride 1, figure stride 10) the metrics are those of the whole log, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from .record import FIELD_NAMES, SERIES_FIELDS, LogLayout, Result, Series, phase_maxima

#: memory for the metric series: 12 MiB is every row of 3 rovers for 127 s at 1 kHz
SERIES_BYTES = 12 << 20
#: memory for the figures' rows (every field): 8 MiB is ~9 800 rows of 3 rovers
LOG_BYTES = 8 << 20


def stride_for(rows: int, row_bytes: int, budget_bytes: int) -> int:
    """The smallest stride s whose every-s-th rows of ``rows`` (and the last row) fit in
    ``budget_bytes`` at ``row_bytes`` each (at least 2 rows are always kept)."""
    keep = max(2, budget_bytes // max(1, row_bytes) - 1)
    return max(1, math.ceil(rows / keep))


def series_row_bytes(n: int) -> int:
    """Bytes of one row of the metric series for ``n`` rovers."""
    return 4 * 8 + 4 + n * (8 + 8 + 4 + 1)


class Digest:
    """A sink that keeps a bounded digest of one fleet's run (see the module docstring).

    ``rows``: the rows the run plans to log; ``names``, ``zone_names``, ``phase_kinds``:
    the fleet's Result metadata; ``terrain`` and ``radius_m`` (N,): for the clearance
    (None: no obstacles to measure).
    """

    def __init__(self, names: tuple[str, ...], rows: int, zone_names: tuple[str, ...] = (),
                 phase_kinds: dict | None = None, terrain=None, radius_m: np.ndarray | None = None,
                 series_bytes: int = SERIES_BYTES, log_bytes: int = LOG_BYTES) -> None:
        n = len(names)
        self.names = tuple(names)
        self.stride = stride_for(rows, LogLayout(n, n - 1, 1).row_bytes, log_bytes)
        self.series_stride = stride_for(rows, series_row_bytes(n), series_bytes)
        cap = -(-rows // self.stride) + 1  # (+1: the last row)
        self.log = Result.empty(self.names, cap, zone_names)
        self.log.phase_kinds = dict(phase_kinds or {})
        cap_s = -(-rows // self.series_stride) + 1
        self._series: dict[str, np.ndarray] = {
            "t_s": np.zeros(cap_s), "formation_error": np.zeros(cap_s),
            "v_cmd_m_s": np.zeros(cap_s), "omega_cmd_rad_s": np.zeros(cap_s),
            "phase": np.zeros(cap_s, np.int32), "speed": np.zeros((cap_s, n)),
            "mu": np.zeros((cap_s, n)), "zone": np.zeros((cap_s, n), np.int32),
            "saturated": np.zeros((cap_s, n), bool)}
        self.kept = 0  # rows kept of the log
        self.kept_series = 0
        self._terrain = terrain if terrain is not None and radius_m is not None else None
        self._radius = radius_m
        self._clearance: list | None = None
        self._phase_max: dict = {}  # over every row
        self._saturated_rows = np.zeros(n, dtype=np.int64)
        self._last: Result | None = None  # the last row seen (a copy)
        self._last_row = -1  # its row number in the run

    # -- the sink interface ---------------------------------------------------------------
    def write_block(self, log: Result, start: int, stop: int) -> None:
        """Keep what the digest keeps of rows [start, stop) of ``log``."""
        if stop <= start:
            return
        run_row = log.row0 + np.arange(start, stop)  # the rows' numbers in the run
        pick = start + np.flatnonzero(run_row % self.stride == 0)
        self.kept = _append(self.log, self.kept, log, pick)
        pick = start + np.flatnonzero(run_row % self.series_stride == 0)
        if pick.size:
            a, b = self.kept_series, self.kept_series + pick.size
            s = self._series
            for name in SERIES_FIELDS:
                s[name][a:b] = getattr(log, name)[pick]
            v = log.v_m_s[pick]
            s["speed"][a:b] = np.hypot(v[..., 0], v[..., 1])  # as Result.speed_m_s
            self.kept_series = b
        self._phase_max = phase_maxima(log.phase[start:stop], log.formation_error[start:stop],
                                       self._phase_max)
        self._saturated_rows += log.saturated[start:stop].sum(axis=0)
        if self._terrain is not None:
            self._merge_clearance(self._terrain.smallest_clearance(log.xy_m[start:stop],
                                                                   self._radius), log, start)
        self._last = log.take(np.array([stop - 1]))
        self._last_row = int(run_row[-1])

    def close(self, events: list | None = None) -> None:
        """The last row joins the digest if its strides left it out."""
        if self._last is None:
            return
        row = self._last_row
        if row % self.stride:
            self.kept = _append(self.log, self.kept, self._last, np.array([0]))
        if row % self.series_stride:
            s, i, last = self._series, self.kept_series, self._last
            for name in SERIES_FIELDS:
                s[name][i] = getattr(last, name)[0]
            s["speed"][i] = last.speed_m_s()[0]
            self.kept_series = i + 1
        self._last = None
        if events is not None:
            self.log.events = events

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
        with the metric series in ``series``."""
        out = self.log.head(self.kept)
        out.row_stride = self.stride
        m, s = self.kept_series, self._series
        out.series = Series(self.names, **{f: s[f][:m] for f in SERIES_FIELDS},
                            speed=s["speed"][:m], events=out.events, phase_kinds=out.phase_kinds,
                            stride=self.series_stride, rows=self._last_row + 1,
                            phase_max=self._phase_max, saturated_rows=self._saturated_rows,
                            clearance=self._clearance)
        return out


def _append(dst: Result, at: int, src: Result, rows: np.ndarray) -> int:
    """Copy rows ``rows`` of ``src`` into ``dst`` from row ``at``; the next free row."""
    if rows.size == 0:
        return at
    end = at + rows.size
    if end > dst.t_s.shape[0]:
        raise RuntimeError(f"digest overflow: {end} rows planned for {dst.t_s.shape[0]}")
    for name in FIELD_NAMES:
        getattr(dst, name)[at:end] = getattr(src, name)[rows]
    return end
