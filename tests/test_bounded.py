"""Bounded runs (issue 18): memory bounded by the block, not by the run.

A bounded run's log is a sliding window that the sinks read block by block, and what the
figures and metrics need is kept by a digest (rover_mj.digest). The run itself is the same
bits; the sinks get the same rows; the metrics are those of the whole log (exactly while
the series stride is 1, and over every row for the maxima, saturation counts and clearance
at any stride).
"""

from __future__ import annotations

import math
import mmap

import numpy as np
import pytest
from test_batch import PAPER

from rover_mj.digest import Digest
from rover_mj.experiment import recording_sinks
from rover_mj.metrics import paper_metrics, summarize
from rover_mj.paths import experiments_dir
from rover_mj.record import FIELD_NAMES, LogLayout, Series
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation
from rover_mj.sinks.mcap_sink import read_archive

ROUTE = experiments_dir() / "paper_mission_path" / "scenario.toml"


def _thinned(full: np.ndarray, stride: int) -> np.ndarray:
    """Every stride-th row of ``full`` and its last row."""
    keep = full[::stride]
    return keep if (full.shape[0] - 1) % stride == 0 else np.concatenate([keep, full[-1:]])


class _Copy:
    """A sink that copies every row it is handed, in the run's numbering (log.row0)."""

    def __init__(self) -> None:
        self.next_row, self.parts = 0, []

    def write_block(self, log, start: int, stop: int) -> None:
        assert log.row0 + start == self.next_row  # every row once, in order
        if start > 0:  # the row before a block is there (the sinks' flag-change rule)
            assert log.t_s[start - 1] < log.t_s[start]
        self.parts.append({nm: getattr(log, nm)[start:stop].copy() for nm in FIELD_NAMES})
        self.next_row = log.row0 + stop

    def close(self, events) -> None:
        pass

    def rows(self) -> dict:
        return {nm: np.concatenate([p[nm] for p in self.parts]) for nm in FIELD_NAMES}


@pytest.mark.slow
@pytest.mark.parametrize("mission", [PAPER, ROUTE])
def test_the_paper_mission_bounded_keeps_its_metrics_and_its_bits(mission):
    """The whole paper mission, timed and by route, bounded and not: the same summary and
    paper table (the series stride is 1 at 98 000 rows; the route mission's log is sized
    for 3x its nominal time, which must not thin it), the digest's rows are the log's every
    s-th and last, the events are the same, and the loop's log holds a window."""
    sc = load_scenario(mission)
    full_sim, bounded_sim = Simulation(sc), Simulation(sc)
    full = full_sim.run()
    res = bounded_sim.run(bounded=True)
    assert res.series.stride == 1 and res.row_stride > 1
    assert bounded_sim.loop._log.rows < full.t_s.size // 10  # a window of a few blocks
    assert summarize(res, sc, bounded_sim.terrain) == summarize(full, sc, full_sim.terrain)
    a, b = paper_metrics(full), paper_metrics(res)
    assert [r.key for r in a] == [r.key for r in b]
    assert np.array_equal([r.ours for r in a], [r.ours for r in b], equal_nan=True)
    for name in FIELD_NAMES:
        assert np.array_equal(getattr(res, name), _thinned(getattr(full, name), res.row_stride)), name
    assert res.events == full.events and res.aborted == full.aborted
    assert summarize(full, sc, full_sim.terrain)["clearance"]["min_clearance_m"] is not None


def test_a_sliding_window_hands_every_row_once_with_the_bits_of_a_whole_log():
    """Blocks of 7 ms slide the window every few blocks: a sink still gets every row once,
    in order, each one the row of an unbounded run; the threaded writer and a stop poll
    change nothing."""
    sc = load_scenario(PAPER)
    full = Simulation(sc).run(6.0)
    for threaded in (True, False):
        sink = _Copy()
        sim = Simulation(sc)
        sim.loop.drive(6.0, 1, {0: (sink,)}, block_s=0.007, should_stop=lambda: False,
                       threaded=threaded, bounded=True)
        got = sink.rows()
        for name in FIELD_NAMES:
            assert np.array_equal(got[name], getattr(full, name)), (name, threaded)


def test_a_bounded_run_writes_the_archive_of_an_unbounded_one(tmp_path):
    """The MCAP archive is written from the window as from a whole log: every message the
    same (the decimation and the flag-change rows count rows of the run)."""
    sc = load_scenario(PAPER)
    topics = []
    for bounded in (False, True):
        sim = Simulation(sc)
        out = tmp_path / str(bounded)
        out.mkdir()
        sim.run(12.0, sinks=recording_sinks(sc, sim, out, rrd=False), bounded=bounded)
        topics.append(read_archive(out / "run.mcap").topics)
    assert topics[0].keys() == topics[1].keys()
    for name in topics[0]:
        assert [(t, m.SerializeToString()) for t, m in topics[0][name]] == \
               [(t, m.SerializeToString()) for t, m in topics[1][name]], name


def test_a_digest_past_its_budget_keeps_every_s_th_row_and_exact_extremes():
    """A digest with budgets too small for the run: its series are every s-th row (and the
    last), while the phase maxima, saturation counts and smallest clearances are those of
    every row, whatever the blocks."""
    sc = load_scenario(PAPER)
    sim = Simulation(sc)
    full = sim.run(40.0)
    rows = full.t_s.size
    radius = np.array([r.radius_m for r in sc.rovers])
    digest = Digest(full.names, rows, full.zone_names, full.phase_kinds, sim.terrain, radius,
                    series_bytes=200_000, log_bytes=400_000)
    cuts = [0, 1, 2, 999, 5000, 5001, 17_321, rows - 1, rows]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        digest.write_block(full.head(b), a, b)
    digest.close(full.events)
    res = digest.result()
    whole = Series.of(full)
    s = res.series
    for name in ("t_s", "formation_error", "v_cmd_m_s", "phase", "speed", "mu", "zone",
                 "saturated"):
        assert np.array_equal(getattr(s, name), _thinned(getattr(whole, name), s.stride)), name
    assert s.rows == rows and s.phase_max == whole.phase_max
    assert np.array_equal(s.saturated_rows, whole.saturated_rows)
    assert s.saturated_rows[1] > 0  # the saturating patch is in these 40 s
    # the exact extremes give the summary of the whole log, but for nothing
    assert summarize(res, sc, sim.terrain) == summarize(full, sc, sim.terrain)
    # the smallest powers of 2 whose rows fit: 200 kB of 99-byte series rows, 400 kB of log rows
    fits = [2020, 400_000 // LogLayout(3, 2, 1).row_bytes]
    for stride, capacity in zip((s.stride, res.row_stride), fits, strict=True):
        assert stride > 1 and -(-rows // stride) <= capacity < -(-rows // (stride // 2))


def test_an_interrupted_bounded_run_keeps_its_last_row():
    sc = load_scenario(PAPER)
    polls = []
    res = Simulation(sc).run(30.0, bounded=True,
                             should_stop=lambda: polls.append(1) or len(polls) > 55)
    assert res.aborted == "interrupted"
    assert math.isclose(res.t_s[-1], res.series.t_s[-1])
    assert res.series.rows == 5501 and math.isclose(res.t_s[-1], 5.5, abs_tol=1e-9)


def test_phase_maxima_merged_by_blocks_are_those_of_one_pass():
    """Also with a NaN in a later block (a value logged as MuJoCo warns): it stays."""
    from rover_mj.record import phase_maxima

    phase = np.array([0, 0, 0, 1, 1, 0])
    value = np.array([1.0, 2.0, np.nan, 0.5, 3.0, 0.25])
    whole = phase_maxima(phase, value)
    for cut in range(phase.size + 1):
        merged = phase_maxima(phase[cut:], value[cut:], phase_maxima(phase[:cut], value[:cut]))
        assert merged.keys() == whole.keys() and math.isnan(merged[0]) and merged[1] == 3.0


def test_a_nan_phase_maximum_reaches_the_summary_whatever_the_phase_order():
    """Rows after the mission are phase -1: a digest meets them last, a whole log sorts them
    first; the largest formation error is NaN either way when one phase's is."""
    from rover_mj.metrics import _top

    assert math.isnan(_top({-1: math.nan, 0: 1.0}.values()))
    assert math.isnan(_top({0: 1.0, -1: math.nan}.values()))
    assert _top({}.values()) == 0.0 and _top([0.5, 2.0]) == 2.0


def _mapping_rss_kib(address: int) -> int | None:
    """Resident KiB of the mapping that starts at ``address`` (None: no such mapping)."""
    with open("/proc/self/smaps") as f:
        lines = f.read().split("\n")
    head = f"{address:x}-"
    for i, line in enumerate(lines):
        if line.startswith(head):
            rss = next(ln for ln in lines[i + 1:] if ln.startswith("Rss:"))
            return int(rss.split()[1])
    return None


def _resident_kib(a: np.ndarray) -> float:
    """Resident KiB of ``a``'s own pages (mincore(2); a smaps mapping may have merged with a
    neighbour's)."""
    import ctypes

    page = mmap.PAGESIZE
    start = a.ctypes.data - a.ctypes.data % page
    n = (a.ctypes.data + a.nbytes - start + page - 1) // page
    vec = (ctypes.c_ubyte * n)()
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mincore.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
    assert libc.mincore(ctypes.c_void_p(start), ctypes.c_size_t(n * page), vec) == 0
    return sum(v & 1 for v in vec) * page / 1024


def _mapped(a: np.ndarray) -> bool:
    """Whether ``a``'s memory is an mmap (zeros_populated's) rather than numpy's own."""
    base = a
    while isinstance(base, np.ndarray):
        base = base.base
    return isinstance(getattr(base, "obj", base), mmap.mmap)


@pytest.mark.skipif(not getattr(mmap, "MAP_POPULATE", 0), reason="MAP_POPULATE is Linux's")
def test_the_log_is_mapped_when_allocated_and_unmapped_with_it():
    """The log's pages are mapped at allocation, not faulted one by one inside the loop (a
    first write cost ~10x a second there), and the mapping goes with the array. A log sized
    beyond what its run is expected to write (a route mission's margin, the paper mission's
    turns that end on a heading) has only the expected rows' pages mapped."""
    import numba

    from rover_mj.record import POPULATE_MIN_BYTES, zeros_populated

    for shape, dtype in (((256, 256), np.float64), ((3, 5), np.bool_), ((200, 300), np.int32)):
        a = zeros_populated(shape, dtype)
        assert a.shape == shape and a.dtype == dtype and not a.any()
        # what the compiled loop is typed on: a read-only array would compile it again
        assert numba.typeof(a) == numba.typeof(np.zeros(shape, dtype))
        assert _mapped(a) == (a.nbytes >= POPULATE_MIN_BYTES)
    big = zeros_populated((2048, 4096), np.float64)  # 64 MiB, not yet written
    address = big.ctypes.data
    assert _mapping_rss_kib(address) == 64 * 1024  # every page resident (np.zeros: ~0)
    del big
    assert _mapping_rss_kib(address) is None  # unmapped
    lazy = zeros_populated((2048, 4096), np.float64, populate=False)
    assert not _mapped(lazy)
    part = zeros_populated((2048, 4096), np.float64, populate=512)  # the first quarter
    assert _mapped(part)
    # every page of the first 512 rows (16 MiB), none after (no huge pages on a plain mmap
    # unless the system forces them: then at most one 2 MiB page more). (Measured before
    # anything reads it: a read maps the zero page, which mincore counts.)
    assert 16 * 1024 <= _resident_kib(part) <= 16 * 1024 + 2048
    assert not part.any()
    # the loop's own log: the rows each run is expected to write (rover_mj.route)
    from rover_mj.route import expected_time_s

    for name in ("paper_mission", "paper_mission_path", "demo"):
        sc = load_scenario(experiments_dir() / name / "scenario.toml")
        sim = Simulation(sc)
        sim.loop.begin()
        buf = sim.loop._log.buffers[0]
        assert _mapped(buf), name
        expected = min(buf.shape[0], int(round(expected_time_s(sc) / sc.physics.dt_s)) + 1)
        kib = expected * buf.shape[1] * 8 / 1024
        rss = _resident_kib(buf)
        assert kib - 4 <= rss <= kib + 2048 + 4, (name, rss, kib, buf.nbytes / 1024)
        if name != "demo":  # (the paper's missions: sized beyond what they are expected to write)
            assert rss < 0.9 * buf.nbytes / 1024, name
