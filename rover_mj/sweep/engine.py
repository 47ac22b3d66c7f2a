"""Engines: run ``fn(batch)`` for many batches, on this machine or on a cluster.

Every engine has one method, ``map_batches(fn, batches, should_stop)``, a generator of
``(batch index, rows | exception)`` in order of completion. ``fn`` must be a picklable
top-level function (the sweep passes :func:`rover_mj.sweep.runner.run_batch`). An engine
never raises for a failing batch: the exception is yielded in place of the rows, and the
caller turns it into failed rows. ``should_stop()`` is polled a few times a second; once
it returns True no new batch is submitted, batches still running get ``grace_s`` seconds
to finish (those are yielded), then the rest are abandoned and the workers stopped.

* :class:`SerialEngine`: in this process, one batch after the other (tests, debugging).
* :class:`ProcessEngine`: a local ``concurrent.futures.ProcessPoolExecutor``.
* :class:`DaskEngine`: a ``dask.distributed`` cluster (``pip install rover_mj[dask]``).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from ..errors import InputError

#: seconds a stopped sweep waits for the batches already running
STOP_GRACE_S = 2.0
#: how often the engines poll ``should_stop`` (s)
POLL_S = 0.1
#: a process pool that breaks this many times before any batch finished ends the sweep
MAX_DEAD_POOLS = 3
#: environment variables of the driver handed to the process pool's workers
ENV_PREFIX = "ROVER_MJ_"
#: the forkserver imports this first: it runs a tiny mission so that every worker forked
#: from it starts with MuJoCo loaded and the numba kernels compiled (measured on the
#: tests' 3-rover mission: first mission 0.35 s instead of 1.4-2.6 s with "spawn")
FORKSERVER_PRELOAD = ["rover_mj.sweep._warm"]

Outcome = tuple[int, Any]  # (batch index, rows | BaseException)


def _never() -> bool:
    return False


class Engine(Protocol):
    """What the sweep driver needs from an engine."""

    def map_batches(self, fn: Callable[[Any], Any], batches: Sequence[Any],
                    should_stop: Callable[[], bool] | None = None) -> Iterator[Outcome]:
        """Yield ``(i, fn(batches[i]) or the exception it raised)`` as batches complete."""
        ...

    def describe(self) -> str:
        """One line for the log: which engine, how many workers."""
        ...


class SerialEngine:
    """Runs every batch in this process, in order."""

    def map_batches(self, fn: Callable[[Any], Any], batches: Sequence[Any],
                    should_stop: Callable[[], bool] | None = None) -> Iterator[Outcome]:
        """See :class:`Engine`; a running batch always finishes (no grace period)."""
        stop = should_stop or _never
        for i, batch in enumerate(batches):
            if stop():
                return
            try:
                rows = fn(batch)
            except Exception as exc:  # noqa: BLE001 - the caller makes failed rows of it
                yield i, exc
            else:
                yield i, rows

    def describe(self) -> str:
        return "serial (this process)"


def die_with_parent() -> None:
    """This process gets SIGTERM when its parent dies (Linux prctl PR_SET_PDEATHSIG), and
    exits now if the parent is already gone: a sweep's forkserver dies with its driver, and
    each worker with the forkserver, so a SIGKILLed driver leaves no orphans (issue 18). A
    no-op where prctl is not available."""
    import ctypes
    import ctypes.util

    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        return
    if os.getppid() != parent or parent == 1:  # it died before the call
        os._exit(1)


def _worker_init(env: dict[str, str]) -> None:
    die_with_parent()  # (the forkserver, the worker's parent, dies with the driver)
    # Ctrl-C on a terminal signals the whole process group: only the driver decides
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # a forkserver was started with the environment of its time: take the driver's now
    for k in [k for k in os.environ if k.startswith(ENV_PREFIX) and k not in env]:
        del os.environ[k]
    os.environ.update(env)


def default_context() -> str:
    """``forkserver`` where there is one (Linux, macOS), else ``spawn``."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


class ProcessEngine:
    """A local process pool with a bounded number of batches in flight.

    Args:
        workers: worker processes (>= 1).
        max_in_flight: batches submitted and not yet collected (default 2 x workers).
        context: multiprocessing start method. ``"forkserver"`` (the default where it
            exists) forks the workers from a clean, single-threaded server process that
            has run one tiny mission (:data:`FORKSERVER_PRELOAD`), so a worker starts in
            milliseconds, warm; ``"spawn"`` starts a clean interpreter per worker (about 2 s
            of imports and numba cache loading each); ``"fork"`` copies the driver, which
            runs pyarrow's writer threads: not safe, not offered by the CLI.
        retries: a batch whose worker died (``BrokenProcessPool``: killed, out of memory,
            segfault) is retried this many times, alone on a rebuilt pool, before it is
            reported failed. Batches that were running beside it are retried too.
        grace_s: seconds a stopped sweep waits for running batches.
    """

    def __init__(self, workers: int, max_in_flight: int | None = None, context: str | None = None,
                 retries: int = 1, grace_s: float = STOP_GRACE_S) -> None:
        if workers < 1:
            raise InputError("<cli>", "--workers", f"must be >= 1, got {workers}")
        self.workers = workers
        self.max_in_flight = max(1, max_in_flight if max_in_flight is not None else 2 * workers)
        self.context = context or default_context()
        self.retries = retries
        self.grace_s = grace_s
        self.rebuilds = 0  # pools rebuilt after a worker died (for tests and the log)

    def describe(self) -> str:
        return f"process pool, {self.workers} workers ({self.context})"

    def _pool(self) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context(self.context)
        if self.context == "forkserver":
            ctx.set_forkserver_preload(FORKSERVER_PRELOAD)
        env = {k: v for k, v in os.environ.items() if k.startswith(ENV_PREFIX)}
        return ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_worker_init,
                                   initargs=(env,))

    def map_batches(self, fn: Callable[[Any], Any], batches: Sequence[Any],
                    should_stop: Callable[[], bool] | None = None) -> Iterator[Outcome]:
        """See :class:`Engine`. Raises RuntimeError if the workers keep dying before any
        batch has finished (they cannot start: run with ``--engine serial`` to see why)."""
        stop = should_stop or _never
        todo: deque[int] = deque(range(len(batches)))
        retry: deque[int] = deque()  # batches that were running when a worker died
        breaks: Counter[int] = Counter()
        running: dict[Future, int] = {}
        pool = self._pool()
        stopped = False
        dead_pools = 0  # pools broken so far
        finished_any = False

        def settle(fut: Future, i: int) -> Outcome | None:
            """A finished future's outcome; None when its batch is queued again (or dropped
            because the sweep is stopping: it has no row and runs on resume)."""
            nonlocal finished_any
            exc = fut.exception()
            if isinstance(exc, BrokenProcessPool):
                if stop():
                    return None
                breaks[i] += 1
                if breaks[i] > self.retries:
                    return i, exc
                retry.append(i)
                return None
            finished_any = True
            return (i, exc) if exc is not None else (i, fut.result())

        try:
            while True:
                if stop():
                    stopped = True
                    break
                try:
                    if retry:  # after a worker died: one suspect at a time, alone
                        if not running:
                            running[pool.submit(fn, batches[retry[0]])] = retry[0]
                            retry.popleft()
                    else:
                        while todo and len(running) < self.max_in_flight:
                            running[pool.submit(fn, batches[todo[0]])] = todo[0]
                            todo.popleft()
                except (BrokenProcessPool, EOFError, OSError) as err:
                    # it died between two waits, or its forkserver died starting a worker (a
                    # signal to the whole process group: a stop, if one was asked for)
                    if stop():
                        stopped = True
                        break
                    if not running:  # nothing submitted: the pool could not start at all
                        dead_pools += 1
                        if not finished_any and dead_pools >= MAX_DEAD_POOLS:
                            raise RuntimeError(
                                f"the process pool could not start its workers {dead_pools} "
                                f"times ({type(err).__name__}: {err}); run with --engine "
                                "serial to see why") from None
                if not running:
                    if not todo and not retry:
                        break
                    pool = self._rebuild(pool)  # submit found it broken
                    continue
                done, _ = wait(running, timeout=POLL_S, return_when=FIRST_COMPLETED)
                broken = any(isinstance(f.exception(), BrokenProcessPool) for f in done)
                if broken:  # every other running batch fails with it: collect them all
                    done = set(done) | wait(running).done
                for fut in done:
                    out = settle(fut, running.pop(fut))
                    if out is not None:
                        yield out
                if broken:
                    dead_pools += 1
                    if not finished_any and dead_pools >= MAX_DEAD_POOLS:
                        raise RuntimeError(f"the process pool's workers died {dead_pools} times "
                                           "before finishing any batch; run with --engine serial "
                                           "to see why")
                    pool = self._rebuild(pool)
            if stopped and running:
                done, _ = wait(running, timeout=self.grace_s)
                for fut in done:
                    i = running.pop(fut)
                    exc = fut.exception()
                    if not isinstance(exc, BrokenProcessPool):  # killed with us: runs on resume
                        yield (i, exc) if exc is not None else (i, fut.result())
        finally:
            if running or stopped:
                _terminate(pool)
            else:
                pool.shutdown(wait=True)

    def _rebuild(self, pool: ProcessPoolExecutor) -> ProcessPoolExecutor:
        _terminate(pool)
        self.rebuilds += 1
        return self._pool()


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what is queued, end the workers (running batches are lost)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + 5.0
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)
    pool.shutdown(wait=True)


class DaskEngine:
    """A ``dask.distributed`` cluster: a running scheduler, or a local one.

    Args:
        address: the scheduler (``tcp://HOST:8786``); None starts a ``LocalCluster``.
        workers: local cluster only: worker processes (default: CPU count), one thread each.
        processes: local cluster only: False runs the workers as threads of this process.
        max_in_flight: batches submitted and not yet collected (default 2 x the cluster's
            threads, re-read as workers join).
        grace_s: seconds a stopped sweep waits for running batches.

    A worker that dies is handled by dask itself (the scheduler reschedules its tasks; a
    batch that killed ``distributed.scheduler.allowed-failures`` workers fails with
    ``KilledWorker``, which becomes failed rows).
    """

    def __init__(self, address: str | None = None, workers: int | None = None, processes: bool = True,
                 max_in_flight: int | None = None, grace_s: float = STOP_GRACE_S) -> None:
        try:
            import distributed  # noqa: F401 - only checks it is there
        except ImportError:
            raise InputError("<cli>", "--engine", "dask is not installed: pip install "
                             "'rover_mj[dask]' (or pip install 'dask[distributed]')") from None
        if workers is not None and workers < 1:
            raise InputError("<cli>", "--workers", f"must be >= 1, got {workers}")
        self.address = address
        self.workers = workers
        self.processes = processes
        self.max_in_flight = max_in_flight
        self.grace_s = grace_s

    def describe(self) -> str:
        if self.address:
            return f"dask scheduler {self.address}"
        return f"dask local cluster, {self.workers or os.cpu_count()} workers"

    def _client(self) -> tuple[Any, Any]:
        from distributed import Client, LocalCluster

        if self.address:
            try:
                return Client(self.address, timeout="20s"), None
            except (OSError, TimeoutError) as exc:
                raise InputError("<cli>", "--address", f"cannot reach the dask scheduler "
                                 f"{self.address}: {exc}") from None
        cluster = LocalCluster(n_workers=self.workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=self.processes, dashboard_address=None)
        return Client(cluster), cluster

    def _limit(self, client: Any) -> int:
        if self.max_in_flight is not None:
            return max(1, self.max_in_flight)
        return max(2, 2 * sum(client.nthreads().values()))

    def map_batches(self, fn: Callable[[Any], Any], batches: Sequence[Any],
                    should_stop: Callable[[], bool] | None = None) -> Iterator[Outcome]:
        """See :class:`Engine`."""
        from distributed import wait as dwait

        stop = should_stop or _never
        client, cluster = self._client()
        todo: deque[int] = deque(range(len(batches)))
        running: dict[Any, int] = {}
        limit, limit_t = self._limit(client), time.monotonic()
        stopped = False

        def outcome(fut: Any, i: int) -> Outcome:
            if fut.status == "finished":
                return i, fut.result()
            try:
                exc = fut.exception()
            except Exception as err:  # noqa: BLE001 - a cancelled future raises here
                exc = err
            return i, exc if exc is not None else RuntimeError(f"dask task {fut.status}")

        try:
            while True:
                if stop():
                    stopped = True
                    break
                if time.monotonic() - limit_t > 1.0:
                    limit, limit_t = self._limit(client), time.monotonic()
                while todo and len(running) < limit:
                    i = todo.popleft()
                    running[client.submit(fn, batches[i], pure=False, key=f"rover-mj-batch-{i}-"
                                          f"{os.getpid()}-{time.monotonic_ns()}")] = i
                if not running:
                    break
                try:
                    done = dwait(list(running), timeout=POLL_S, return_when="FIRST_COMPLETED").done
                except TimeoutError:
                    continue
                for fut in done:
                    yield outcome(fut, running.pop(fut))
            if stopped and running:
                try:
                    dwait(list(running), timeout=self.grace_s)
                except TimeoutError:
                    pass
                for fut in [f for f in running if f.done()]:
                    yield outcome(fut, running.pop(fut))
        finally:
            if running:
                client.cancel(list(running))
            client.close()
            if cluster is not None:
                cluster.close()


def make_engine(name: str, workers: int | None = None, address: str | None = None) -> Engine:
    """The engine a CLI name stands for (``serial``, ``process``, ``dask``)."""
    if address and name != "dask":
        raise InputError("<cli>", "--address", "only the dask engine takes a scheduler address")
    if name == "serial":
        return SerialEngine()
    if name == "process":
        return ProcessEngine(workers or os.cpu_count() or 1)
    if name == "dask":
        return DaskEngine(address, workers)
    raise InputError("<cli>", "--engine", f"unknown engine {name!r}; engines: serial, process, dask")


__all__ = ["DaskEngine", "Engine", "ProcessEngine", "STOP_GRACE_S", "SerialEngine", "make_engine"]
