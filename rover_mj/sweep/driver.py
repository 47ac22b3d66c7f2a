"""The sweep driver: missions -> batches -> an engine -> Parquet parts -> summary."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from ..atomic import FolderLock
from .engine import Engine
from .results import PartWriter, read_results, schema_for, write_manifest
from .runner import failed_row, run_batch
from .spec import Mission, SweepSpec
from .summary import write_summary


@dataclass
class SweepReport:
    """What one invocation did.

    Attributes:
        total: missions in the (possibly --limit-ed) list.
        skipped: missions already done in ``out`` (an ok row), not run again.
        ran: missions run now (ok + failed).
        ok: missions run now that succeeded.
        failed: missions run now that failed.
        interrupted: stopped before the summary: a mission without a row, or a stop asked
            for after the last batch (then every row is there and the summary is not).
        wall_s: wall time of the run phase (s).
        parts: Parquet parts written now.
        summary: files of the summary (empty unless the sweep is complete).
        ids: the missions' ids, in order (``read_results(out, ids=rep.ids)``: this sweep's
            rows alone, in a folder that also holds rows of other draws).
    """

    total: int
    skipped: int
    ran: int = 0
    ok: int = 0
    failed: int = 0
    interrupted: bool = False
    wall_s: float = 0.0
    parts: int = 0
    summary: tuple[Path, ...] = ()
    ids: tuple[str, ...] = ()


class Progress:
    """Missions done on stderr: a bar on a terminal, else one line per part."""

    def __init__(self, total: int, bar: bool, stream: TextIO | None = None) -> None:
        self.total, self.bar, self.t0 = max(total, 1), bar, time.perf_counter()
        self.stream = stream or sys.stderr

    def update(self, done: int, failed: int) -> None:
        el = time.perf_counter() - self.t0
        rate = 60.0 * done / el if el > 0 else 0.0
        eta = (self.total - done) / (rate / 60.0) if rate > 0 else float("nan")
        text = (f"{done} / {self.total} missions, {failed} failed, {rate:.1f}/min, "
                f"{el:.0f} s elapsed" + (f", ~{eta:.0f} s left" if eta == eta else ""))
        if self.bar:
            k = int(30 * min(1.0, done / self.total))
            self.stream.write(f"\r[{'#' * k}{'.' * (30 - k)}] {text}   ")
        else:
            self.stream.write(f"rover-mj sweep: {text}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.bar:
            self.stream.write("\n")
            self.stream.flush()


def batches_of(missions: Sequence[Mission], size: int) -> list[list[Mission]]:
    """Consecutive batches of ``size`` missions (the last may be shorter)."""
    return [list(missions[i:i + size]) for i in range(0, len(missions), size)]


def run_sweep(spec: SweepSpec, missions: Sequence[Mission], out_dir: str | Path, engine: Engine,
              batch_size: int = 8, progress: Progress | None = None,
              should_stop: Callable[[], bool] | None = None,
              batch_fn: Callable[[Sequence[Mission]], list[dict[str, Any]]] = run_batch,
              summary: bool = True, lock: bool = True) -> SweepReport:
    """Run the missions not yet done in ``out_dir``, a part per finished batch; write the
    summary (``summary.md``, plots) once every mission has a row, unless ``summary`` is
    False. ``should_stop()`` ends it early (resumable: the same call again runs the rest).
    The folder is locked meanwhile (rover_mj.atomic.FolderLock: a second driver on it is
    refused in one line), unless ``lock`` is False (the caller holds the lock)."""
    if lock:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    with FolderLock(Path(out_dir)) if lock else contextlib.nullcontext():
        return _run_sweep(spec, missions, out_dir, engine, batch_size, progress, should_stop,
                          batch_fn, summary)


def _run_sweep(spec: SweepSpec, missions: Sequence[Mission], out_dir: str | Path,
               engine: Engine, batch_size: int, progress: Progress | None,
               should_stop: Callable[[], bool] | None,
               batch_fn: Callable[[Sequence[Mission]], list[dict[str, Any]]],
               summary: bool) -> SweepReport:
    schema = schema_for(spec)
    writer = PartWriter(out_dir, schema)  # refuses another sweep's folder before writing anything
    done = writer.finished_ids()
    todo = [m for m in missions if m.id not in done]
    rep = SweepReport(total=len(missions), skipped=len(missions) - len(todo),
                      ids=tuple(m.id for m in missions))
    batches = batches_of(todo, batch_size)
    t0 = time.perf_counter()
    if progress is not None:
        progress.total = max(len(todo), 1)
    try:
        for i, outcome in engine.map_batches(batch_fn, batches, should_stop):
            if isinstance(outcome, BaseException):
                rows = [failed_row(m, outcome) for m in batches[i]]
            else:
                rows = outcome
            writer.write(rows)
            if rep.parts == 0:  # the folder exists now (an engine that cannot start leaves none)
                write_manifest(out_dir, spec, schema)
            rep.parts += 1
            rep.ran += len(rows)
            n_ok = sum(1 for r in rows if r["ok"])
            rep.ok += n_ok
            rep.failed += len(rows) - n_ok
            if progress is not None:
                progress.update(rep.ran, rep.failed)
    finally:
        rep.wall_s = time.perf_counter() - t0
        if progress is not None:
            progress.close()
    have = rep.skipped + rep.ran
    # a stop asked for after the last batch (during its write) still stops: no summary, and
    # the same call again writes it (a Ctrl-C is never swallowed by a sweep that was fast)
    rep.interrupted = have < len(missions) or (should_stop is not None and should_stop())
    if rep.parts == 0 and Path(out_dir).is_dir():
        write_manifest(out_dir, spec, schema)
    if summary and not rep.interrupted and missions:
        table = read_results(out_dir, ids=[m.id for m in missions])
        rep.summary = tuple(write_summary(out_dir, spec, table, rep.wall_s, rep.ran))
    return rep


__all__ = ["Progress", "SweepReport", "batches_of", "run_sweep"]


def sweep_script_parser(doc: str, name: str) -> Any:
    """The command line of a Monte Carlo script (experiments/): ``--out`` (default
    ``runs/<name>-<time>``), ``--workers``, ``--engine``, ``--limit`` (the first N missions)
    and ``--duration`` (every mission cut to S simulated seconds: a quick look)."""
    import argparse

    from ..experiment import positive

    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--out", default=f"runs/{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    ap.add_argument("--workers", type=positive(int), default=2)
    ap.add_argument("--engine", default="process", choices=("process", "serial", "dask"))
    ap.add_argument("--limit", type=positive(int))
    ap.add_argument("--duration", type=positive(),
                    help="simulated seconds per mission (a quick look)")
    return ap


def run_script_sweep(spec_path: str | Path, args: Any,
                     then: Callable[[SweepReport], Any] | None = None) -> Any:
    """Run the sweep ``spec_path`` as a script's ``args`` (:func:`sweep_script_parser`) say:
    resumable into ``args.out``; returns run_sweep's report, or ``then(report)``'s result
    (the script's own outputs: written while the folder is still locked)."""
    from .engine import make_engine
    from .spec import expand, load_sweep, spec_with_duration

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out):  # (before the quick look's spec is written into it)
        path = spec_with_duration(spec_path, out, args.duration) if args.duration else spec_path
        spec = load_sweep(path)
        rep = run_sweep(spec, expand(spec, limit=args.limit), out,
                        make_engine(args.engine, args.workers, None), lock=False)
        return rep if then is None else then(rep)
