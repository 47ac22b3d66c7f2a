"""A guard beside the run's sinks: the run stops while its disk still has room to close
its files (docs/mission-loop.md, "A full disk").

Writing on into a full disk leaves files that end mid-chunk, and the Rerun SDK's file
writer only logs that it stopped. So :class:`FreeSpace` is handed every block before the
other sinks are. When less than ``min_free_bytes`` stay free under the output folder, it
raises :class:`rover_mj.errors.OutputError`. The loop then writes no further block and
closes every sink: the archive and the recording are complete up to the block before.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import OutputError

#: the room a run keeps free to close its files (the archive's index, the recording's last
#: batch and footer: a few MB for the paper mission), with a margin
MIN_FREE_BYTES = 32 << 20


def free_bytes(path: str | Path) -> int:
    """Bytes an unprivileged writer may still use on the file system of ``path``."""
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


class FreeSpace:
    """A sink that checks the free space under ``out`` before each block (and at once)."""

    def __init__(self, out: str | Path, min_free_bytes: int = MIN_FREE_BYTES) -> None:
        self.out, self.min_free = Path(out), int(min_free_bytes)
        self.check(None)

    def check(self, t_s: float | None) -> None:
        """Raise OutputError when less than ``min_free_bytes`` are free."""
        free = free_bytes(self.out)
        if free < self.min_free:
            when = "before the run" if t_s is None else f"at t = {t_s:.3f} s"
            raise OutputError(self.out, f"only {free / 2**20:.2f} MB free on its disk (the "
                              f"run keeps {self.min_free / 2**20:.0f} MB to close its files): "
                              f"stopped {when}; the files hold the run up to there")

    def write_block(self, log, start: int, stop: int) -> None:
        if stop > start:
            self.check(float(log.t_s[start]))

    def close(self, events=None) -> None:
        pass


#: the archive's size per rover and archived row (bytes), at least: 3 rovers at 100 Hz take
#: ~750 B a row (run.mcap of the paper mission), so this underestimates, and only a run
#: that cannot fit is refused
ARCHIVE_BYTES_PER_ROVER_ROW = 200


def check_room(sc, duration_s: float | None, rate_hz: float, out: str | Path) -> None:
    """Refuse, before anything is written, a run whose archive cannot fit in the free space
    under ``out`` (or its nearest existing parent): an InputError naming the key that sets
    the run's length. ``rate_hz``: the archive's rate; ``duration_s``: the CLI's, if any."""
    from ..errors import InputError
    from ..route import expected_time_s, run_length_key
    from .mcap_sink import archive_stride

    total_s = expected_time_s(sc) if duration_s is None else float(duration_s)
    row_dt_s = sc.physics.dt_s * archive_stride(rate_hz, sc.physics.dt_s)  # (as the archive)
    rows = total_s / row_dt_s + 1
    need = rows * ARCHIVE_BYTES_PER_ROVER_ROW * len(sc.rovers)
    where = Path(out).absolute()
    while not where.exists() and where != where.parent:
        where = where.parent
    free = free_bytes(where)
    if need + MIN_FREE_BYTES > free:
        file, key = run_length_key(sc, duration_s)
        raise InputError(file, "phases" if key == "physics.dt_s" else key,  # (their sum)
                         f"{total_s:g} s at {1.0 / row_dt_s:g} Hz needs an "
                         f"archive of at least {need / 1e9:.3g} GB, and {where} has "
                         f"{free / 1e9:.3g} GB free: run shorter or lower --log-rate")
