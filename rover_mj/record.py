"""What a run records: the field table, the per-run :class:`Result` and :class:`Event`.

:data:`FIELDS` is the one declaration of every logged signal: its name, the axis its
second dimension runs over, its trailing shape, dtype, unit and the equation it
implements. The run's :class:`Result`, the compiled loop's log buffers
(rover_mj.fleet_loop) and the per-fleet split of a batch all derive from it.
"""

from __future__ import annotations

import mmap
from dataclasses import dataclass, field, fields
from typing import Any, cast

import numpy as np

#: (name, axis, trailing shape, dtype, unit, meaning). Axis: "t" the row only (T,); "n" per
#: rover (T, N, ...); "f" per follower (T, F, ...); "k" per fleet ((T,) in a Result, (T, K)
#: in a batch's log). Row i holds the state observed at t_i ("before": what step i acts on)
#: and what step i computed from it ("after").
FIELDS: tuple[tuple[str, str, tuple[int, ...], type, str, str], ...] = (
    ("t_s", "t", (), np.float64, "s", "time of the observation"),
    ("xy_m", "n", (2,), np.float64, "m", "position r_n"),
    ("v_m_s", "n", (2,), np.float64, "m/s", "velocity v_n"),
    ("heading_rad", "n", (), np.float64, "rad", "heading psi_n (Eq. 5, held at rest)"),
    ("mu", "n", (), np.float64, "-", "true Coulomb coefficient under the rover"),
    ("beta_s_per_m", "n", (), np.float64, "s/m", "true viscous coefficient"),
    ("zone", "n", (), np.int32, "-", "zone index (0 = default)"),
    ("theta", "f", (4, 2), np.float64, "-, s/m",
     "estimates (mu_n, mu_0n, beta_n, beta_0n) x (X, Y) used in the step (Eqs. 45-48)"),
    ("f_desired_n", "n", (2,), np.float64, "N", "desired force before saturation (Eqs. 29, 38)"),
    ("f_applied_n", "n", (2,), np.float64, "N", "delivered force (Eqs. 9-10, 30, 39)"),
    ("saturated", "n", (), np.bool_, "-", "actuator saturated this step"),
    ("signal", "n", (), np.bool_, "-", "saturation signal on (leader: local) (Sec. VI.B)"),
    ("v_cmd_m_s", "k", (), np.float64, "m/s", "v_0d the PI gets, shaped and adapted (Eq. 69)"),
    ("omega_cmd_rad_s", "k", (), np.float64, "rad/s", "omega_0d the PI gets (Eq. 70)"),
    ("psi_cmd_rad", "k", (), np.float64, "rad", "psi_0d (Eq. 28)"),
    ("v_mission_m_s", "k", (), np.float64, "m/s", "mission target speed"),
    ("omega_mission_rad_s", "k", (), np.float64, "rad/s", "mission target turn rate"),
    ("speed_factor", "k", (), np.float64, "-", "lambda applied to the commands (Eq. 71)"),
    ("phase", "k", (), np.int32, "-", "phase index (-1 after the last)"),
    ("formation_error", "k", (), np.float64, "-",
     "formation error on true positions, fraction (Eq. 36)"),
    ("e_m", "f", (2,), np.float64, "m", "tracking error e_n (Eq. 32)"),
    ("e_dot_m_s", "f", (2,), np.float64, "m/s", "e_n dot (Eq. 33)"),
    ("estimating", "f", (), np.bool_, "-", "estimates integrating this step (Sec. VI.A)"),
    ("in_formation", "f", (), np.bool_, "-", "in-formation flag"),
    ("lyapunov", "f", (), np.float64, "m^2/s^2", "V_n (Eq. 54)"),
    ("lyapunov_rate", "f", (), np.float64, "m^2/s^3", "analytic V_n dot (Eq. 59)"),
    ("q_n_m", "f", (), np.float64, "m", "slot Q_N in force"),
    ("q_s_m", "f", (), np.float64, "m", "slot Q_S in force (convoy: arc distance)"),
    ("formation_error_perceived", "k", (), np.float64, "-",
     "formation error the followers perceive: Eq. 36 on the leader state they received"),
    ("omega_0_rad_s", "k", (), np.float64, "rad/s",
     "the leader's sensed turn rate omega_0, as broadcast (0 at rest)"),
    ("route_s_m", "k", (), np.float64, "m",
     "route missions: the leader's arc length along the route (0 otherwise)"),
    ("cross_track_m", "k", (), np.float64, "m",
     "route missions: the leader's cross-track error, > 0 left of the route (0 otherwise)"),
    ("xy_sensed_m", "n", (2,), np.float64, "m",
     "position the rover's laws saw (rover_mj.sensing; = xy_m without a sensing model)"),
    ("v_sensed_m_s", "n", (2,), np.float64, "m/s",
     "velocity the rover's laws saw (= v_m_s without a sensing model)"),
    ("z_m", "n", (), np.float64, "m",
     "ground height under the rover (a map's [elevation]; 0 on flat ground)"),
    ("slope_hat", "f", (2,), np.float64, "m/s^2",
     "slope estimate Delta_hat, X and Y (docs/slopes.md; 0 without the estimator)"),
)
#: the field names, in FIELDS order (the compiled loop's log tuple has this order)
FIELD_NAMES = tuple(f[0] for f in FIELDS)
#: each field's axis
AXIS = {f[0]: f[1] for f in FIELDS}


@dataclass
class Event:
    """Something that happened at one instant (logged to /fleet/events)."""

    t_s: float
    kind: str  # phase_start, saturation_reported, saturation_cleared, in_formation, ...
    rover: str  # rover name, or "" for the fleet
    value: float
    text: str


#: the text of each event about one rover (one wording for every caller)
ROVER_EVENT_TEXT = {
    "impassable": "{rover} cannot move on this terrain (saturated at ~0 m/s): the fleet stops",
    "collision": "{rover} touches an obstacle at {value:.2f} m/s",
    "saturation_reported": "{rover} saturated at {value:.3f} m/s",
    "saturation_cleared": "{rover} unsaturated at {value:.3f} m/s",
    "in_formation": "{rover} in formation",
    "leader_lost": ("{rover} has not heard the leader for {value:g} s (expiry_s): it brakes to a "
                    "stop in place"),
    "leader_heard": "{rover} hears the leader again",
    "rendezvous_stalled": ("{rover} makes no progress towards its slot ({value:.2f} m away for "
                           "{stall_s:g} s): blocked? the leader keeps waiting"),
}


def rover_event(t_s: float, kind: str, rover: str, value: float, stall_s: float = 0.0) -> Event:
    """The event ``kind`` (a key of :data:`ROVER_EVENT_TEXT`) about ``rover`` at ``t_s``;
    ``value``: its speed (m/s) or error (m), ``stall_s``: the stall time of a stall."""
    value = float(value)
    text = ROVER_EVENT_TEXT[kind].format(rover=rover, value=value, stall_s=float(stall_s))
    return Event(t_s, kind, rover, value, text)


def field_shape(name: str, rows: int, n: int, nf: int, kk: int | None = None
                ) -> tuple[int, ...]:
    """Shape of field ``name`` for ``rows`` rows, ``n`` rovers, ``nf`` followers and, for a
    batch's log, ``kk`` fleets (None: a Result, whose fleet fields are (T,))."""
    _, axis, trailing, *_ = FIELDS[FIELD_NAMES.index(name)]
    if axis == "t" or (axis == "k" and kk is None):
        return (rows, *trailing)
    return (rows, cast(int, {"n": n, "f": nf, "k": kk}[axis]), *trailing)  # kk is set when axis == "k"


#: the packed log's three buffers, by dtype: float64, bool, int32
_BUFFER = {np.float64: 0, np.bool_: 1, np.int32: 2}


#: below this many bytes a buffer is plain np.zeros (a mapping costs a system call or two)
POPULATE_MIN_BYTES = 64 * 1024
#: above this many bytes it is plain np.zeros too: a huge log is not made resident up front
POPULATE_MAX_BYTES = 1 << 30


def zeros_populated(shape: tuple[int, int], dtype: type, populate: bool | int = True
                    ) -> np.ndarray:
    """A zeroed, writable, C-contiguous array whose pages the kernel maps when it is made.

    np.zeros leaves the pages unmapped, so the loop's first write to each 4 KiB of the log
    faulted, one page at a time, inside the mission loop: a 74 KiB row of 100 fleets cost
    105-128 us to write the first time and 11 us after (numpy asks for huge pages on large
    arrays, which this machine compacts on the fault; 38 us without). Mapped with
    MAP_POPULATE, the same 57 MB take 19-23 ms in the kernel at allocation, against ~100 ms
    of faults in the loop (docs/mission-loop.md, "The log's memory").

    ``populate``: True, every row's pages; an int n, only the first n rows' (all of them
    if n >= the rows; a log sized beyond the rows its run is expected to write: the rest
    are mapped as they are written, and cost no memory if never written); False or 0,
    none. It is np.zeros without
    MAP_POPULATE (not Linux), when less than :data:`POPULATE_MIN_BYTES` would be mapped,
    above :data:`POPULATE_MAX_BYTES`, or if the mapping is refused.
    """
    dt = np.dtype(dtype)
    nbytes = int(np.prod(shape)) * dt.itemsize
    rows = int(shape[0])
    want = rows if populate is True else min(max(int(populate), 0), rows)
    prefix = (nbytes // rows) * want if rows else 0  # (all rows: nbytes)
    flag = getattr(mmap, "MAP_POPULATE", 0)
    if not (flag and prefix >= POPULATE_MIN_BYTES and nbytes <= POPULATE_MAX_BYTES):
        return np.zeros(shape, dt)
    flags = getattr(mmap, "MAP_PRIVATE", 0) | getattr(mmap, "MAP_ANONYMOUS", 0)
    try:  # (anonymous: zeroed; unmapped with the array)
        buf = mmap.mmap(-1, nbytes, flags=flags | (flag if prefix == nbytes else 0))
    except OSError:
        return np.zeros(shape, dt)
    if prefix < nbytes:  # the first rows only: one write per page maps it
        np.frombuffer(buf, dtype=np.uint8, count=prefix)[::mmap.PAGESIZE] = 0
    return np.frombuffer(buf, dtype=dt).reshape(shape)


class LogLayout:
    """Where each field of :data:`FIELDS` lives in the packed row buffers of a run's log.

    A log is three 2-D buffers, a row per logged step: float64, bool and int32 (T, W_b).
    Field ``i`` occupies columns ``offset[i]:offset[i] + width[i]`` of buffer
    ``buffer[i]``, its values in C order over (rover | follower | fleet, trailing shape):
    the compiled loop writes a row with plain loops, and :meth:`view` gives the field as a
    (T, N | F | K, ...) array that shares the buffer's memory (no copy).
    """

    def __init__(self, n: int, nf: int, kk: int) -> None:
        self.n, self.nf, self.kk = n, nf, kk
        self.buffer = np.zeros(len(FIELDS), dtype=np.int64)
        self.offset = np.zeros(len(FIELDS), dtype=np.int64)
        self.width = np.zeros(len(FIELDS), dtype=np.int64)
        used = [0, 0, 0]
        for i, (name, _, _, dtype, _, _) in enumerate(FIELDS):
            b = _BUFFER[dtype]
            w = int(np.prod(field_shape(name, 1, n, nf, kk)[1:], dtype=np.int64))
            self.buffer[i], self.offset[i], self.width[i] = b, used[b], w
            used[b] += w
        self.widths = tuple(used)

    @property
    def row_bytes(self) -> int:
        """Bytes of one logged row (float64, bool, int32 buffers)."""
        return 8 * self.widths[0] + self.widths[1] + 4 * self.widths[2]

    def allocate(self, rows: int, populate: bool | int = True
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Zeroed (rows, W) buffers: float64, bool, int32, the memory of every row (True) or
        of the first ``populate`` rows mapped at once (:func:`zeros_populated`)."""
        return (zeros_populated((rows, self.widths[0]), np.float64, populate),
                zeros_populated((rows, self.widths[1]), np.bool_, populate),
                zeros_populated((rows, self.widths[2]), np.int32, populate))

    def view(self, buffers: tuple, name: str) -> np.ndarray:
        """Field ``name`` of ``buffers`` as a (T, N | F | K, ...) view."""
        i = FIELD_NAMES.index(name)
        buf = buffers[self.buffer[i]]
        block = buf[:, self.offset[i]:self.offset[i] + self.width[i]]
        shape = field_shape(name, buf.shape[0], self.n, self.nf, self.kk)
        out = block.reshape(shape) if len(shape) > 1 else block[:, 0]
        assert out.size == 0 or np.shares_memory(out, buf), name
        return out


#: the metric series: the fields rover_mj.metrics reads (with each rover's speed)
SERIES_FIELDS = ("t_s", "formation_error", "v_cmd_m_s", "omega_cmd_rad_s", "phase", "mu",
                 "zone", "saturated")


def speed_of(v_m_s: np.ndarray) -> np.ndarray:
    """Speeds |v| (m/s) of velocities ``v_m_s`` (..., 2)."""
    return np.hypot(v_m_s[..., 0], v_m_s[..., 1])


def phase_maxima(phase: np.ndarray, value: np.ndarray, into: dict | None = None) -> dict:
    """The largest ``value`` (T,) in each phase index of ``phase`` (T,), merged ``into`` the
    maxima of earlier rows (index -> float)."""
    out = dict(into or {})
    if phase.size == 0:
        return out
    index, where = np.unique(phase, return_inverse=True)
    top = np.full(index.size, -np.inf)
    with np.errstate(invalid="ignore"):  # (a NaN is kept, as max() keeps it)
        np.maximum.at(top, where, value)
    for p, v in zip(index.tolist(), top.tolist(), strict=True):
        out[p] = float(np.maximum(out.get(p, v), v))  # (a NaN stays, as in one pass)
    return out


@dataclass
class Series:
    """What rover_mj.metrics reads of a run, at most every ``stride``-th row (1: every row):
    t_s (T,), formation_error, v_cmd_m_s, omega_cmd_rad_s, phase (T,); speed (T, N) (m/s),
    mu, zone, saturated (T, N). A bounded run keeps these (rover_mj.digest) beside a thinner
    log for the figures. Over every row, whatever the stride: ``rows`` logged,
    ``phase_max`` (the largest formation error in each phase index), ``saturated_rows`` (N,)
    and ``clearance``, each rover's smallest clearance to the obstacles,
    ``(c_m, obstacle, t_s)`` (None: not kept, computed from the log's positions)."""

    names: tuple[str, ...]
    t_s: np.ndarray
    formation_error: np.ndarray
    v_cmd_m_s: np.ndarray
    omega_cmd_rad_s: np.ndarray
    phase: np.ndarray
    speed: np.ndarray
    mu: np.ndarray
    zone: np.ndarray
    saturated: np.ndarray
    events: list = field(default_factory=list)
    phase_kinds: dict = field(default_factory=dict)
    stride: int = 1
    rows: int = 0
    phase_max: dict = field(default_factory=dict)
    saturated_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    clearance: list | None = None

    @classmethod
    def of(cls, res: Result) -> Series:
        """A log's own series: views of its rows (no copy; speed computed)."""
        return cls(res.names, **{f: getattr(res, f) for f in SERIES_FIELDS},
                   speed=res.speed_m_s(), events=res.events, phase_kinds=res.phase_kinds,
                   stride=res.row_stride, rows=int(res.t_s.size),
                   phase_max=phase_maxima(res.phase, res.formation_error),
                   saturated_rows=res.saturated.sum(axis=0))

    def speed_m_s(self) -> np.ndarray:
        """(T, N) speeds (as :meth:`Result.speed_m_s`)."""
        return self.speed


@dataclass
class Result:
    """Everything a run logged, one row per logged step (see :data:`FIELDS` for each
    field's meaning and unit). Shapes: T steps, N rovers, F followers."""

    names: tuple[str, ...]
    t_s: np.ndarray  # (T,)
    xy_m: np.ndarray  # (T, N, 2)
    v_m_s: np.ndarray  # (T, N, 2)
    heading_rad: np.ndarray  # (T, N)
    f_desired_n: np.ndarray  # (T, N, 2) before saturation
    f_applied_n: np.ndarray  # (T, N, 2) delivered
    saturated: np.ndarray  # (T, N) bool
    signal: np.ndarray  # (T, N) bool
    mu: np.ndarray  # (T, N)
    beta_s_per_m: np.ndarray  # (T, N)
    zone: np.ndarray  # (T, N) int
    e_m: np.ndarray  # (T, F, 2)
    e_dot_m_s: np.ndarray  # (T, F, 2)
    theta: np.ndarray  # (T, F, 4, 2)
    estimating: np.ndarray  # (T, F) bool
    in_formation: np.ndarray  # (T, F) bool
    lyapunov: np.ndarray  # (T, F)
    lyapunov_rate: np.ndarray  # (T, F)
    formation_error: np.ndarray  # (T,)
    v_cmd_m_s: np.ndarray  # (T,)
    omega_cmd_rad_s: np.ndarray  # (T,)
    psi_cmd_rad: np.ndarray  # (T,)
    v_mission_m_s: np.ndarray  # (T,)
    omega_mission_rad_s: np.ndarray  # (T,)
    speed_factor: np.ndarray  # (T,)
    phase: np.ndarray  # (T,) int
    q_n_m: np.ndarray  # (T, F)
    q_s_m: np.ndarray  # (T, F)
    formation_error_perceived: np.ndarray  # (T,)
    omega_0_rad_s: np.ndarray  # (T,)
    route_s_m: np.ndarray  # (T,)
    cross_track_m: np.ndarray  # (T,)
    xy_sensed_m: np.ndarray  # (T, N, 2)
    v_sensed_m_s: np.ndarray  # (T, N, 2)
    z_m: np.ndarray  # (T, N)
    slope_hat: np.ndarray  # (T, F, 2)
    events: list = field(default_factory=list)  # list[Event]
    phase_kinds: dict = field(default_factory=dict)  # phase index -> kind
    zone_names: tuple[str, ...] = field(default=())
    aborted: str = ""  # why the mission stopped early ("" = it did not)
    #: the run's row number of this log's row 0: > 0 in a sliding window of a bounded run
    #: (sinks number rows from the run's start: ``row0 + i``)
    row0: int = 0
    #: a bounded run's digest keeps every ``row_stride``-th row (rover_mj.digest); 1 = all
    row_stride: int = 1
    #: the metric series (rover_mj.metrics reads them): None = this log's own rows
    series: Series | None = None

    @classmethod
    def empty(cls, names: tuple[str, ...], rows: int, zone_names: tuple[str, ...] = ()) -> Result:
        """A log of ``rows`` zeroed rows for the rovers ``names`` (index 0 = leader)."""
        n = len(names)
        arrays: dict[str, Any] = {name: np.zeros(field_shape(name, rows, n, n - 1), dtype)
                                  for name, _, _, dtype, _, _ in FIELDS}
        return cls(names=tuple(names), zone_names=tuple(zone_names), **arrays)

    def head(self, rows: int, row0: int = 0) -> Result:
        """This log's first ``rows`` rows as views (metadata and the event list shared): what a
        sink is handed, so that it never reads a row the loop has not written yet; ``row0``:
        the run's row number of row 0."""
        return self._with_rows({name: getattr(self, name)[:rows] for name in FIELD_NAMES},
                               row0=row0)

    def take(self, rows: np.ndarray) -> Result:
        """A copy of the rows ``rows`` (indices into this log; metadata shared)."""
        return self._with_rows({name: getattr(self, name)[rows] for name in FIELD_NAMES})

    @classmethod
    def concat(cls, parts: list[Result]) -> Result:
        """The rows of ``parts`` one after another (metadata of the first)."""
        return parts[0]._with_rows({name: np.concatenate([getattr(p, name) for p in parts])
                                    for name in FIELD_NAMES})

    def _with_rows(self, arrays: dict[str, Any], row0: int = 0) -> Result:
        """A Result of ``arrays`` (every field) with this one's metadata (shared)."""
        return Result(names=self.names, events=self.events, phase_kinds=self.phase_kinds,
                      zone_names=self.zone_names, aborted=self.aborted, row0=row0, **arrays)

    def speed_m_s(self) -> np.ndarray:
        """(T, N) speeds."""
        return speed_of(self.v_m_s)

    def events_of(self, kind: str) -> list:
        """Events of one kind."""
        return [e for e in self.events if e.kind == kind]


def _check_fields() -> None:
    """Result declares exactly the FIELDS arrays (plus its metadata)."""
    arrays = {f.name for f in fields(Result)} - {"names", "events", "phase_kinds", "zone_names",
                                                 "aborted", "row0", "row_stride", "series"}
    assert arrays == set(FIELD_NAMES), arrays ^ set(FIELD_NAMES)


_check_fields()
