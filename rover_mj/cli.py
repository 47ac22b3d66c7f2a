"""The ``rover-mj`` command line.

    rover-mj run [SCENARIO.toml] [--out DIR] [--duration S]
    rover-mj world [SCENARIO.toml] --xml WORLD.xml
    rover-mj recover BROKEN.mcap FIXED.mcap
    rover-mj view RUN.mcap [--rrd OUT.rrd]
    rover-mj sweep SPEC.toml --out DIR [--engine process|dask|serial] [--workers N] ...

Bad input (scenario, terrain map, model, arguments) prints one line naming the
file, the key and what is wrong, and exits with status 2 before anything runs.
"""

from __future__ import annotations

import argparse
import functools
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any, NoReturn

from . import __version__
from .atomic import FolderLock, output_folder, output_parent, write_text
from .errors import InputError, OutputError
from .paths import experiments_dir

#: the main job: the paper's Sec. VII mission
DEFAULT_SCENARIO = experiments_dir() / "paper_mission" / "scenario.toml"


#: the output-folder locks the command under way holds (released when it returns)
_LOCKS: list[FolderLock] = []


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's own errors: status 2, one line
        self.print_usage(sys.stderr)
        self.exit(2, f"rover-mj: error: <cli>: {message}\n")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="rover-mj", description="MuJoCo testbed for adaptive rover formations")
    ap.add_argument("--version", action="version", version=f"rover_mj {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run a scenario and write its outputs")
    run.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                     help="scenario TOML file (default: the paper mission)")
    run.add_argument("--out", help="output folder (default: runs/<scenario>-<time>/)")
    run.add_argument("--duration", type=float, help="simulated time (s), overrides the scenario's")
    run.add_argument("--spawn", action="store_true", help="also stream to a live Rerun viewer")
    run.add_argument("--log-rate", type=float, default=100.0,
                     help="rate of the continuous signals in the MCAP archive (Hz; decisions "
                     "such as saturation flips are always written at their exact step)")
    run.add_argument("--no-rrd", action="store_true", help="do not write the Rerun recording")
    run.add_argument("--viewer", action="store_true",
                     help="watch in MuJoCo's passive viewer, in real time (needs a display)")
    run.add_argument("--render", metavar="DIR",
                     help="write offscreen PNG frames of the scene into DIR (MUJOCO_GL=egl)")
    run.add_argument("--render-fps", type=float, default=10.0, help="frames per simulated second")
    run.add_argument("--progress", choices=("auto", "bar", "lines", "off"), default="auto",
                     help="progress on stderr: a bar (auto: only on a terminal), or one line "
                     "per second of simulated time")
    view = sub.add_parser("view", help="open an MCAP archive in the Rerun viewer (same layout)")
    view.add_argument("archive", help="a run.mcap")
    view.add_argument("--rrd", help="write the recording here instead of opening a viewer")
    again = sub.add_parser("rerun", help="run an archived run again from its MCAP alone "
                           "(its resolved scenario, map and model files are attachments)")
    again.add_argument("archive", help="a run.mcap")
    again.add_argument("--out", required=True, help="output folder (the inputs go to OUT/inputs/)")
    again.add_argument("--no-rrd", action="store_true", help="do not write the Rerun recording")
    again.add_argument("--progress", choices=("auto", "bar", "lines", "off"), default="auto")
    rec = sub.add_parser("recover", help="turn a truncated MCAP (a killed run) into a valid file")
    rec.add_argument("broken", help="the truncated file (e.g. run.mcap.part)")
    rec.add_argument("fixed", help="the valid, indexed file to write")
    world = sub.add_parser("world", help="write a scenario's compiled world as MJCF (for simulate)")
    world.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO), help="scenario TOML file")
    world.add_argument("--xml", required=True, help="output MJCF file (open it with "
                       "`python -m mujoco.viewer --mjcf=FILE` or MuJoCo's simulate)")
    sw = sub.add_parser("sweep", help="run a sweep / Monte Carlo over a scenario (docs/sweeps.md)")
    sw.add_argument("spec", help="sweep spec TOML file")
    sw.add_argument("--out", required=True, help="results folder; the same command again resumes it")
    sw.add_argument("--engine", choices=("process", "dask", "serial"), default="process",
                    help="where missions run: a local process pool (default), a dask cluster, "
                    "or this process")
    sw.add_argument("--workers", type=int, help="worker processes (default: the CPU count)")
    sw.add_argument("--address", help="dask scheduler address, tcp://HOST:8786 (default: a local "
                    "dask cluster)")
    sw.add_argument("--batch-size", type=int, default=8, help="missions per batch (default 8)")
    sw.add_argument("--fleets-per-world", type=int, default=8,
                    help="missions of a batch simulated together as fleets of one MuJoCo world "
                    "(default 8; 1 = one world per mission)")
    sw.add_argument("--limit", type=int, help="only the first N missions (smoke tests)")
    sw.add_argument("--record", metavar="IDS|first:N",
                    help="also archive these missions (comma-separated mission ids, or the first "
                    "N) as OUT/records/<id>/run.mcap, as rover-mj run archives a run")
    sw.add_argument("--progress", action="store_true",
                    help="progress on stderr also when it is not a terminal")
    return ap


def cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep.driver import Progress, run_sweep
    from .sweep.engine import make_engine
    from .sweep.runner import run_batch
    from .sweep.spec import expand, load_sweep

    for name, value in (("--batch-size", args.batch_size), ("--limit", args.limit),
                        ("--workers", args.workers), ("--fleets-per-world", args.fleets_per_world)):
        if value is not None and value < 1:
            raise InputError("<cli>", name, f"must be >= 1, got {value}")
    out = Path(args.out)
    spec = load_sweep(args.spec)
    started = time.monotonic()

    def validating(done: int, total: int) -> None:  # a line every 2 s of a long validation
        if done < total or time.monotonic() - started >= 2.0:
            print(f"rover-mj: sweep {spec.name}: validated {done} of {total} missions",
                  file=sys.stderr, flush=True)

    # every mission's scenario checked before any runs
    missions = expand(spec, limit=args.limit, progress=validating)
    record = _record_ids(args.record, missions)
    engine = make_engine(args.engine, args.workers, args.address)
    output_folder(out)  # (only now: bad input writes nothing; run_sweep locks it)
    tty = sys.stderr.isatty()
    progress = Progress(len(missions), bar=tty) if tty or args.progress else None
    stop = {"requested": False}

    def request_stop(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
        stop["requested"] = True  # no new batch; finished batches are written

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        batch_fn = functools.partial(run_batch, fleets_per_world=args.fleets_per_world,
                                     record=record, record_dir=str(out.resolve()))
        rep = run_sweep(spec, missions, out, engine, args.batch_size, progress,
                        should_stop=lambda: stop["requested"], batch_fn=batch_fn)
    except RuntimeError as exc:
        print(f"rover-mj: error: {exc}", file=sys.stderr)
        return 1
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    done = rep.skipped + rep.ran
    if rep.interrupted:
        print(f"rover-mj: sweep {spec.name} interrupted: {done} of {rep.total} missions have a row "
              f"in {out}; the same command resumes it", file=sys.stderr)
        return 130 if stop["requested"] else 1
    print(f"rover-mj: sweep {spec.name}: {rep.ran} missions run ({rep.failed} failed), {rep.skipped} "
          f"already done, in {rep.wall_s:.1f} s with {engine.describe()}; {out / 'summary.md'}")
    return 0


def _record_ids(value: str | None, missions: list) -> frozenset[str]:
    """The mission ids ``--record`` names (refused in one line if one is unknown)."""
    if not value:
        return frozenset()
    if value.startswith("first:"):
        try:
            n = int(value[len("first:"):])
        except ValueError:
            n = -1
        if n < 1:
            raise InputError("<cli>", "--record", f"first:N needs an integer N >= 1, got {value!r}")
        return frozenset(m.id for m in missions[:n])
    ids = [v.strip() for v in value.split(",") if v.strip()]
    known = {m.id for m in missions}
    unknown = [i for i in ids if i not in known]
    if unknown or not ids:
        raise InputError("<cli>", "--record", f"no mission with id {unknown[0] if unknown else value!r} "
                         f"in this sweep (ids look like {missions[0].id!r}; or use first:N)"
                         if missions else "this sweep has no missions")
    return frozenset(ids)


def cmd_world(args: argparse.Namespace) -> int:
    from .scenario import load_scenario
    from .sim import terrain_of
    from .world import build_world

    sc = load_scenario(args.scenario)
    out = output_parent(Path(args.xml), "--xml")
    xml = build_world(sc, terrain_of(sc)).to_xml()
    write_text(out, xml)
    print(f"rover-mj: wrote {out} ({len(sc.rovers)} rovers)")
    return 0


class TimedSinks:
    """The run's sinks, with the wall time spent in them (for the timing breakdown)."""

    def __init__(self, sinks: list) -> None:
        self.sinks, self.wall_s = sinks, 0.0

    def wrap(self) -> tuple:
        return tuple(_Timed(s, self) for s in self.sinks)


class _Timed:
    def __init__(self, sink, clock: TimedSinks) -> None:
        self.sink, self.clock = sink, clock

    def write_block(self, log, start: int, stop: int) -> None:
        t0 = time.perf_counter()
        self.sink.write_block(log, start, stop)
        self.clock.wall_s += time.perf_counter() - t0

    def close(self, events=None) -> None:
        t0 = time.perf_counter()
        self.sink.close(events)
        self.clock.wall_s += time.perf_counter() - t0


def cmd_run(args: argparse.Namespace) -> int:
    from . import IMPORTED_AT
    from .route import expected_time_s
    from .scenario import load_scenario
    from .sim import Simulation

    t_imported = time.perf_counter()
    if args.duration is not None and not args.duration > 0:
        raise InputError("<cli>", "--duration", f"must be > 0, got {args.duration}")
    # faults and link delays are checked against the run's length: --duration, if given
    sc = load_scenario(args.scenario, run_s=args.duration)
    if not args.log_rate > 0:
        raise InputError("<cli>", "--log-rate", f"must be > 0, got {args.log_rate}")
    if not args.log_rate <= (1.0 + 1e-9) / sc.physics.dt_s:  # (also inf and nan)
        raise InputError("<cli>", "--log-rate", (
            f"at most one row per step, 1 / physics.dt_s = {1.0 / sc.physics.dt_s:g} Hz; got "
            f"{args.log_rate:g} (the archive would say a rate it does not have)"))
    if args.render and not args.render_fps > 0:
        raise InputError("<cli>", "--render-fps", f"must be > 0, got {args.render_fps}")
    from .fleet_loop import check_run_size

    # a run too long is refused before anything is written (it keeps no whole log, but its
    # archive must fit on the disk)
    check_run_size([sc], args.duration, bounded=True)
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    from .sinks.space import check_room

    check_room(sc, args.duration, args.log_rate, out)
    sim = Simulation(sc)
    monitors: list[tuple[Any, int]] = []
    if args.viewer:
        from .viewers import PassiveViewer

        viewer = PassiveViewer(sim)  # checks for a display before anything runs
        monitors.append((viewer, viewer.every))
    if args.render:
        from .viewers import FrameRenderer

        frames = FrameRenderer(sim, args.render, fps=args.render_fps)
        monitors.append((frames, frames.every))
    _lock(out)
    from .experiment import recording_sinks

    sinks = recording_sinks(sc, sim, out, args.log_rate, rrd=not args.no_rrd, spawn=args.spawn,
                            duration_s=args.duration)
    mode = args.progress
    if mode == "auto":
        mode = "bar" if sys.stderr.isatty() else "off"
    if mode != "off":
        total = args.duration if args.duration else expected_time_s(sc)
        sinks.append(Progress(total, bar=mode == "bar"))
    stop = {"requested": False}

    def request_stop(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
        stop["requested"] = True  # the loop stops at its next safe point; files complete

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    timed = TimedSinks(sinks)
    t0 = time.perf_counter()
    try:
        # memory bounded by the block: the figures and results come from the run's digest
        res = sim.run(args.duration, sinks=timed.wrap(), monitors=tuple(monitors),
                      should_stop=lambda: stop["requested"], bounded=True)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        for monitor, _ in monitors:
            monitor.close()  # the viewer's window and thread, the renderer's GL context
    wall = time.perf_counter() - t0
    if res.aborted == "interrupted":
        print(f"rover-mj: interrupted at t = {res.t_s[-1] if res.t_s.size else 0.0:.2f} s; "
              f"the archive and recording in {out} are complete", file=sys.stderr)
        return 130
    from .report import write_outputs

    timing = {"imports": t_imported - IMPORTED_AT, "setup": t0 - t_imported, "run": wall}
    summary = write_outputs(res, sc, sim, out, wall, timing, {"sinks_busy_s": timed.wall_s})
    warned = res.events_of("mujoco_warning")
    if warned:  # the outputs are written (up to the warning), the run is not a success
        print(f"rover-mj: error: {sc.source}: {warned[0].text}; outputs up to there in {out}",
              file=sys.stderr)
        return 1
    timing = summary["timing_s"]
    print("rover-mj: wall time by phase: " + ", ".join(f"{k} {v:.1f} s" for k, v in timing.items())
          + f" ({time.perf_counter() - IMPORTED_AT:.1f} s in all from the package import; the "
          f"run is the loop with the sinks writing beside it in their own thread, busy "
          f"{timed.wall_s:.1f} s)")
    err_max = summary["max_formation_error_outside_step_switches"]
    headline = ("no formation error after the rendezvous (it never ended)" if math.isnan(err_max)
                else f"largest formation error after the rendezvous {100 * err_max:.2f} % (Eq. "
                     "36; outside step switches of formation, where it restarts by design)")
    print(f"rover-mj: {sc.name}: {summary['duration_s']:.1f} s simulated in {wall:.1f} s; "
          f"{headline}; output in {out}")
    if res.aborted:  # (a timed-out rendezvous): the outputs are written, not a success
        print(f"rover-mj: error: {sc.source}: the mission aborted: {res.aborted}; outputs in "
              f"{out}", file=sys.stderr)
        return 1
    return 0


class Progress:
    """A sink that reports progress after each block the other sinks have written."""

    def __init__(self, total_s: float, bar: bool) -> None:
        self.total, self.bar, self.t0 = max(total_s, 1e-9), bar, time.perf_counter()

    def write_block(self, log, start: int, stop: int) -> None:  # noqa: ARG002 - sink interface
        if stop <= 0:
            return
        t = float(log.t_s[stop - 1])
        if self.bar:
            k = int(30 * min(1.0, t / self.total))
            sys.stderr.write(f"\r[{'#' * k}{'.' * (30 - k)}] {t:6.1f} / {self.total:.1f} s sim, "
                             f"{time.perf_counter() - self.t0:5.1f} s wall")
        else:
            sys.stderr.write(f"rover-mj: t = {t:.3f} s written\n")
        sys.stderr.flush()

    def close(self, events=None) -> None:  # noqa: ARG002 - sink interface
        if self.bar:
            sys.stderr.write("\n")


def cmd_view(args: argparse.Namespace) -> int:
    from .sinks.archive import result_from_archive
    from .sinks.rerun_sink import RerunSink

    src = Path(args.archive)
    if src.is_dir():
        raise InputError(str(src), "", "is a folder: give its run.mcap")
    if not src.is_file():
        raise InputError(str(src), "", "file not found")
    _check_mcap(src)
    if args.rrd:
        output_parent(Path(args.rrd), "--rrd")
    try:
        sc, terrain, res = result_from_archive(src)
    except KeyError:
        raise InputError(str(src), "", "an MCAP file, but not a rover_mj archive (no rover_mj "
                         "metadata)") from None
    sink = RerunSink(sc, terrain, res.names, path=args.rrd, spawn=args.rrd is None)
    sink.write_block(res, 0, res.t_s.size)
    sink.close()
    print(f"rover-mj: {src} -> {args.rrd or 'Rerun viewer'} ({res.t_s.size} rows)")
    return 0


def cmd_rerun(args: argparse.Namespace) -> int:
    from .inputs import write_inputs
    from .sinks.archive import archived_inputs

    src = Path(args.archive)
    if not src.is_file():
        raise InputError(str(src), "", "file not found")
    files, duration, rate = archived_inputs(src)
    out = Path(args.out)
    _lock(out)  # (before the inputs are written into it; cmd_run's is this one)
    scenario = write_inputs(files, out / "inputs")
    argv = ["run", str(scenario), "--out", str(out), "--log-rate", repr(rate),
            "--progress", args.progress] + (["--duration", repr(duration)] if duration else [])
    return cmd_run(_parser().parse_args(argv + (["--no-rrd"] if args.no_rrd else [])))


def _lock(out: Path) -> None:
    """Make ``out`` and lock it until the command returns (one writer per folder); a folder
    this command already locked (rerun, then its run) is kept as it is."""
    output_folder(out)
    if not any(lock.path == out / FolderLock.NAME for lock in _LOCKS):
        _LOCKS.append(FolderLock(out))


def _check_mcap(path: Path) -> None:
    """Refuse (one line) a file that does not start with MCAP's magic bytes."""
    with path.open("rb") as fh:
        head = fh.read(8)
    if head != b"\x89MCAP0\r\n":
        raise InputError(str(path), "", "not an MCAP file")


def cmd_recover(args: argparse.Namespace) -> int:
    from .sinks.mcap_sink import recover

    src = Path(args.broken)
    if not src.is_file():
        raise InputError(str(src), "", "file not found")
    _check_mcap(src)
    fixed = output_parent(Path(args.fixed), "fixed")
    n = recover(src, fixed)
    if n == 0:  # an archive of nothing: view would refuse it; say so now, keep nothing
        fixed.unlink(missing_ok=True)
        print(f"rover-mj: error: {src}: no message to recover (the run wrote none before it "
              f"stopped); {args.fixed} not written", file=sys.stderr)
        return 1
    print(f"rover-mj: recovered {n} messages from {src} into {args.fixed}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rover-mj``; returns the exit status."""
    import warnings

    ap = _parser()
    args = ap.parse_args(argv)
    # a warning about the inputs (a route leaving the map's zones): one line, as errors are
    warnings.formatwarning = lambda message, *_a, **_k: f"rover-mj: warning: {message}\n"
    try:
        if args.command == "run":
            return cmd_run(args)
        if args.command == "world":
            return cmd_world(args)
        if args.command == "rerun":
            return cmd_rerun(args)
        if args.command == "recover":
            return cmd_recover(args)
        if args.command == "view":
            return cmd_view(args)
        if args.command == "sweep":
            return cmd_sweep(args)
    except InputError as exc:
        print(f"rover-mj: error: {exc}", file=sys.stderr)
        return 2
    except OutputError as exc:  # a disk full or failing: the files are closed up to there
        print(f"rover-mj: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rover-mj: interrupted", file=sys.stderr)
        return 130
    finally:
        while _LOCKS:
            _LOCKS.pop().close()
    return 1
