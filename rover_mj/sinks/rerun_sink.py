"""Rerun recording of a run (.rrd file and/or a live viewer), written in blocks of rows.

:class:`RerunSink` consumes blocks of rows of a :class:`~rover_mj.sim.Result` with
``rr.send_columns`` (one call per entity and block, never ``rr.log`` per step) on its
own :class:`rerun.RecordingStream`, so several sinks can coexist in one process.
The default blueprint travels with the recording (in an .rrd it is a separate
``blueprint`` store next to the ``recording`` store, same application id).

Timeline: ``sim_time``, a duration (seconds of simulated time from 0).

Entity paths (``<rover>`` and ``<follower>`` are rover names, ``<zone>`` is
``<index>_<zone name>`` with the zone index of :mod:`rover_mj.terrain`; names are
escaped with :func:`rerun.escape_entity_path_part`):

Map, world frame X east, Y north (metres):

* ``/map`` - static ``Transform3D`` flipping Y, so that north is up on screen (the 2D
  view draws +Y downwards); everything below it is logged in world coordinates.
* ``/map/terrain/zones/<zone>/fill`` - static ``LineStrips2D``: the zone filled with
  overlapping horizontal scan-line strips (Rerun 0.41 has no filled 2D polygon),
  coloured by kind (:data:`rover_mj.world.KIND_RGBA`); circles as 48-gons.
* ``/map/terrain/zones/<zone>/outline`` - static ``LineStrips2D``: the zone's boundary,
  labelled with the zone name.
* ``/map/terrain/obstacles/<zone>/fill`` and ``.../outline`` - the same for obstacles,
  darker and drawn above the zones. The default zone is the map view's background.
* ``/map/rovers/<rover>/marker`` - ``Points2D`` at the rover's position; the radius is
  proportional to the rover's mass (the heaviest rover, the paper's leader, gets
  :data:`MARKER_SCALE` times the largest hull radius).
* ``/map/rovers/<rover>/label`` - ``Points2D`` (invisible) just south of the marker,
  carrying the rover's name.
* ``/map/rovers/<rover>/heading`` - ``Arrows2D`` from the rover along its heading.
* ``/map/route`` - static ``LineStrips2D``: a route mission's route (docs/routes.md).
* ``/map/rovers/<rover>/sensed`` - ``Points2D``: what a rover with a sensing model saw of its
  own position (docs/sensing.md), beside its true marker.
* ``/map/rovers/<rover>/trace`` - ``LineStrips2D``, one 2-point segment per logged
  sample (from the previous sample; the first is degenerate). The blueprint shows it
  over a trailing window of ``trail_s`` seconds before the time cursor.

Time series (``Scalars``, with static ``SeriesLines`` names and colours):

* Fig. 3, leader speed commands: ``/plots/commands/speed/{v_cmd,v_mission,speed_factor}``
  (m/s, and lambda, -) and ``/plots/commands/turn_rate/{omega_cmd,omega_mission}`` (rad/s).
* Fig. 4: ``/plots/formation_error/percent`` (100 x Eq. 36 on true positions) and
  ``.../perceived_percent`` (on the leader state the followers received).
* Fig. 5: ``/plots/force/<rover>`` (|F| delivered, N) and ``/plots/speed/<rover>`` (m/s).
* Fig. 6, estimates against true values per follower:
  ``/plots/estimates/<follower>/mu/{mu_n_x,mu_n_y,mu_0n_x,mu_0n_y,true_mu_n,true_mu_0}``
  and ``/plots/estimates/<follower>/beta/{beta_n_x,beta_n_y,beta_0n_x,beta_0n_y,``
  ``true_beta_n,true_beta_0}`` (``true_*_n``: terrain under the follower, ``true_*_0``:
  under the leader, row 0 of the Result).
* Flags, 0/1: ``/plots/flags/saturated/<rover>`` and ``/plots/flags/signal/<rover>``.

A map with elevation (docs/terrain-maps.md) also has a 3-D view, world frame, z up:

* ``/world/terrain`` - static ``Mesh3D``: the ground (rover_mj.terrain_mesh), each vertex
  coloured by the zone under it.
* ``/world/rovers/<rover>`` - ``Points3D``: the rover at its ground height (``z_m``), its
  centre a hull radius above, with its name.

Events: ``/events`` - ``TextLog`` at each :class:`~rover_mj.sim.Event`'s time. An
event is sent with the block whose time range ``[t_start, t_end)`` holds it (the
first block also takes earlier ones), the rest at :meth:`RerunSink.close`.

Decimation: when the Result's rows are closer than ``1 / max_rate_hz`` (100 Hz by
default), only every ``stride``-th row (by global row index) is sent, plus every
row where a saturation or signal flag changes and the row before it, so that the
flags stay exact (the rows sent do not depend on where the blocks are cut, as long
as the row after a block exists when the block is written). All entities share the
same rows.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..record import Result
from ..world import KIND_RGBA

if TYPE_CHECKING:
    from ..scenario import Scenario
    from ..terrain import TerrainMap

TIMELINE = "sim_time"
MAP = "map"
PLOTS = "plots"
EVENTS = "events"
#: a map with elevation: the 3-D view's root (z up, world frame)
WORLD = "world"
LABEL_RGBA = (255, 255, 255, 255)
#: the heaviest rover's marker radius is this many times the largest hull radius
MARKER_SCALE = 2.0
#: vertices of the polygon drawn for a circular zone
CIRCLE_VERTICES = 48
#: default upper bound on the rate of the sent rows (Hz)
MAX_RATE_HZ = 100.0
#: a recording sends at most about this many rows of a run that says how long it is
#: (``duration_s``): 10 min at MAX_RATE_HZ; a longer run is sent at a lower rate. The
#: viewer holds the whole recording in memory, and so does the SDK while writing it
#: (its memory grows with what it has sent: rerun-io/rerun#12623)
MAX_ROWS = 60_000

LEADER_RGB = (220, 40, 40)
FOLLOWER_RGB = ((30, 110, 220), (30, 160, 70), (150, 70, 200), (230, 140, 0), (0, 170, 170),
                (200, 60, 140), (110, 110, 20), (90, 90, 90))
_EST_RGB = {"x": (30, 110, 220), "y": (230, 120, 0), "0x": (120, 170, 240), "0y": (240, 190, 110),
            "true_n": (235, 235, 235), "true_0": (140, 140, 140)}
_LEVEL = {"saturation_reported": "WARN", "impassable": "ERROR", "rendezvous_stalled": "WARN",
          "mission_aborted": "ERROR"}


def _part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def rover_color(i: int) -> tuple[int, int, int]:
    """Display colour of rover ``i`` (0 = leader)."""
    return LEADER_RGB if i == 0 else FOLLOWER_RGB[(i - 1) % len(FOLLOWER_RGB)]


def _rgba8(rgba, scale: float = 1.0) -> list[int]:
    r, g, b, a = rgba
    return [round(255 * min(1.0, c * scale)) for c in (r, g, b)] + [round(255 * a)]


def scanline_fill(ring: np.ndarray, spacing: float) -> tuple[np.ndarray, float]:
    """Horizontal strips covering a simple polygon: ((S, 2, 2) segments, strip radius).

    Scan lines every ``spacing`` metres; each crossing pair (even-odd rule) gives a
    segment. The radius (0.75 spacing) makes neighbouring strips overlap, so the
    polygon reads as filled; segment ends are pulled in by the radius (round caps).
    """
    y0, y1 = float(ring[:, 1].min()), float(ring[:, 1].max())
    n = max(1, int(math.ceil((y1 - y0) / spacing)))
    step = (y1 - y0) / n
    radius = 0.75 * step
    ys = y0 + step * (np.arange(n) + 0.5)
    a, b = ring, np.roll(ring, -1, axis=0)
    segs = []
    for y in ys:
        cross = (a[:, 1] <= y) != (b[:, 1] <= y)
        if not cross.any():
            continue
        aa, bb = a[cross], b[cross]
        xs = np.sort(aa[:, 0] + (y - aa[:, 1]) * (bb[:, 0] - aa[:, 0]) / (bb[:, 1] - aa[:, 1]))
        for xl, xr in zip(xs[0::2], xs[1::2], strict=False):
            inset = min(radius, 0.5 * (xr - xl))
            segs.append(((xl + inset, y), (xr - inset, y)))
    return np.asarray(segs, dtype=float).reshape(-1, 2, 2), radius


def nominal_path(sc: Scenario, step_s: float = 0.5) -> np.ndarray:
    """(K, 2) leader path the mission asks for: each phase's (v_0d, omega_0d) integrated
    from the leader's start (no shaping, no speed adaptation, rendezvous at rest)."""
    from ..mission import phase_motion  # pure Python
    from ..route import is_route, plan_route, route_points

    if is_route(sc):  # a route mission: the route as laid out
        return route_points(plan_route(sc))
    lead = sc.rovers[0]
    x, y = lead.start_xy_m
    psi = math.radians(lead.start_heading_deg)
    pts = [(x, y)]
    for ph, (v, w) in zip(sc.phases, phase_motion(sc), strict=True):
        duration = 0.0 if ph.kind == "rendezvous" else ph.duration_s
        n = max(1, int(math.ceil(duration / step_s)))
        h = duration / n
        for _ in range(n if v > 0 else 0):
            x += v * h * math.cos(psi + 0.5 * w * h)
            y += v * h * math.sin(psi + 0.5 * w * h)
            psi += w * h
            pts.append((x, y))
        if v <= 0:
            psi += w * duration
    return np.asarray(pts, dtype=float)


def map_bounds(sc: Scenario, terrain: TerrainMap, pad_m: float = 1.0) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) framing the map: the zones, the rovers' starts and the
    nominal leader path widened by the largest formation, plus ``pad_m``."""
    from ..formations import slots  # pure numpy

    pts = [np.array([r.start_xy_m for r in sc.rovers], dtype=float)]
    if terrain.zones:
        xmin, ymin, xmax, ymax = terrain.bounds_m()
        pts.append(np.array([[xmin, ymin], [xmax, ymax]]))
    size = 0.0
    nf = len(sc.rovers) - 1
    if nf:
        for form in [sc.formation] + [ph.formation for ph in sc.phases if ph.formation is not None]:
            q_n, q_s = slots(form, nf)
            size = max(size, float(np.max(np.hypot(q_n, q_s))))
    path = nominal_path(sc)
    pts.append(path - size)
    pts.append(path + size)
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0) - pad_m, allp.max(axis=0) + pad_m
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _viewer_executable() -> str | None:
    """The ``rerun`` viewer next to this Python (a venv not on PATH), else None (PATH)."""
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.is_file() else None


def _time_column(t_s: np.ndarray) -> rr.TimeColumn:
    ns = np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
    return rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]"))


def _series(name: str, rgb, width: float = 1.5) -> rr.SeriesLines:
    return rr.SeriesLines(names=name, colors=[rgb], widths=width)


class RerunSink:
    """Writes a run to a Rerun recording (.rrd file and/or a spawned live viewer), in blocks.

    Args:
        scenario: the run's scenario (rover masses and hull radii size the markers).
        terrain: the run's terrain map (drawn once, static).
        names: rover names in fleet order (index 0 = leader), as in ``Result.names``.
        path: write an .rrd file here (complete and readable once :meth:`close` returns).
        spawn: also spawn a Rerun viewer and stream to it live.
        application_id: Rerun application id (the blueprint applies to it).
        trail_s: trailing window of the traces on the map (s); None = the whole past.
        max_rate_hz: send rows at most this often (see the module docstring).
        duration_s: the run's planned length (s), if known: rows are then sent at most every
            ``duration_s / MAX_ROWS`` s as well.

    With neither ``path`` nor ``spawn`` the data stay buffered in the stream.
    """

    def __init__(self, scenario: Scenario, terrain: TerrainMap, names: tuple[str, ...],
                 path: str | Path | None = None, spawn: bool = False,
                 application_id: str = "rover_mj", *, trail_s: float | None = 20.0,
                 max_rate_hz: float = MAX_RATE_HZ, duration_s: float | None = None) -> None:
        self.names = tuple(names)
        n = len(self.names)
        if n != len(scenario.rovers):
            raise ValueError(f"{n} names for {len(scenario.rovers)} rovers")
        self.path = Path(path) if path is not None else None
        self.trail_s = trail_s
        self.min_period_s = 1.0 / max_rate_hz
        if duration_s is not None and duration_s > 0:  # at most ~MAX_ROWS rows of the run
            self.min_period_s = max(self.min_period_s, float(duration_s) / MAX_ROWS)
        self.stride: int | None = None  # decided at the first block with two rows
        self.rows_sent = 0  # rows sent so far (the same for every time series)
        self._closed = False
        self._last_xy: np.ndarray | None = None  # last sent position per rover (traces)
        self._events_sent: set[int] = set()
        self._events: list | None = None  # the run's (live) event list
        self._dt_row: float | None = None
        self._first_block = True
        # rows handed over but not sent yet: sent in batches of ``send_every_s`` of simulated
        # time (one send_columns per entity and batch costs ~0.2 ms; per 1 s block that was
        # most of the sink's time), every block when a live viewer watches; a long run in at
        # most ~30 batches: the SDK keeps ~1.4 kB per chunk sent until the file is closed
        self.send_every_s = 1.0 if spawn else max(10.0, (duration_s or 0.0) / 30.0)
        # (copies of the rows picked: a bounded run's log window moves on under the sink)
        self._pending: list[Result] = []
        self._span: tuple[float, float] | None = None  # t of the first and last row handed over
        self.rover_paths = [f"{MAP}/rovers/{_part(nm)}" for nm in self.names]
        # rovers with a sensing model: what their laws saw is drawn beside the truth
        self._sensed = [r.sensing is not None for r in scenario.rovers]
        self.follower_names = self.names[1:]
        masses = np.array([r.mass_kg for r in scenario.rovers], dtype=float)
        self.marker_radius_m = MARKER_SCALE * max(r.radius_m for r in scenario.rovers) * masses / masses.max()
        self.arrow_length_m = 3.0 * float(self.marker_radius_m.max())
        self.label_offset_m = 0.5 * float(self.marker_radius_m.max())
        self.map_bounds_m = map_bounds(scenario, terrain, pad_m=2.0 * self.arrow_length_m)
        # a map with elevation also gets a 3-D view: the ground as a mesh, the rovers on it
        self.elevated = terrain.elevation is not None
        self.radius_m = np.array([r.radius_m for r in scenario.rovers], dtype=float)
        self.blueprint = self._blueprint(terrain)

        self.rec = rec = rr.RecordingStream(application_id)
        # written as <path>.part and renamed by close(), as the archive is: a file named
        # .rrd is always complete (footer written); a killed run leaves only the .part
        self._part = self.path.with_name(self.path.name + ".part") if self.path else None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        if spawn and self._part is not None:
            rr.spawn(connect=False, executable_path=_viewer_executable(), recording=rec)
            rec.set_sinks(rr.FileSink(str(self._part)), rr.GrpcSink(),
                          default_blueprint=self.blueprint)
        elif spawn:
            rr.spawn(default_blueprint=self.blueprint, executable_path=_viewer_executable(),
                     recording=rec)
        elif self._part is not None:
            rec.save(self._part, default_blueprint=self.blueprint)
        rec.send_recording_name(scenario.name)
        self._log_static(scenario, terrain)

    # -- static content ------------------------------------------------------------------
    def _log_static(self, sc: Scenario, terrain: TerrainMap) -> None:
        rec = self.rec
        # world frame X east, Y north; the 2D view draws +Y down, so flip Y below /map
        rec.log(MAP, rr.Transform3D(mat3x3=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]), static=True)
        xmin, ymin, xmax, ymax = terrain.bounds_m()
        starts = np.array([r.start_xy_m for r in sc.rovers], dtype=float)
        extent = max(xmax - xmin, ymax - ymin, float(np.ptp(starts, axis=0).max()), 1.0)
        spacing = extent / 600.0
        labelled = terrain.labelled_zones()
        for i, zone in enumerate(terrain.zones):
            obstacle = zone.kind == "obstacle"
            group = "obstacles" if obstacle else "zones"
            base = f"{MAP}/terrain/{group}/{_part(f'{i + 1}_{zone.name}')}"
            ring = zone.outline_m(CIRCLE_VERTICES)
            rgba = KIND_RGBA.get(zone.kind, (0.5, 0.5, 0.5, 1.0))
            fill = _rgba8(rgba, 0.8 if obstacle else 1.0)
            edge = _rgba8(rgba, 0.45 if obstacle else 0.7)
            order = (8.0 if obstacle else 2.0) + 0.001 * i  # painter's rule: later zones on top
            height = float(np.ptp(ring[:, 1]))
            segs, radius = scanline_fill(ring, min(spacing, height / 20.0) if height > 0 else 1.0)
            if len(segs):
                rec.log(f"{base}/fill", rr.LineStrips2D(segs, radii=radius, colors=[fill],
                                                        draw_order=order), static=True)
            closed = np.vstack([ring, ring[:1]])
            rec.log(f"{base}/outline", rr.LineStrips2D([closed], radii=1.5 * spacing, colors=[edge],
                                                       draw_order=order + 1.0), static=True)
            # the label on an invisible point, in white (a label takes its entity's colour)
            if i in labelled:
                rec.log(f"{base}/label", rr.Points2D([ring.mean(axis=0)], radii=0.0,
                                                     colors=[LABEL_RGBA], labels=[zone.name],
                                                     show_labels=True, draw_order=50.0),
                        static=True)
        if self.elevated:
            from ..terrain_mesh import terrain_mesh

            verts, tris, colors = terrain_mesh(terrain, also_m=self.map_bounds_m)
            rec.log(f"{WORLD}/terrain", rr.Mesh3D(vertex_positions=verts, triangle_indices=tris,
                                                  vertex_colors=colors), static=True)
            for i, nm in enumerate(self.names):
                rec.log(f"{WORLD}/rovers/{_part(nm)}", rr.Points3D.from_fields(
                    radii=[float(self.radius_m[i])], colors=[rover_color(i)], labels=[nm],
                    show_labels=True), static=True)
        from ..route import is_route

        if is_route(sc):  # the leader's route, under the rovers
            rec.log(f"{MAP}/route", rr.LineStrips2D([nominal_path(sc)], radii=0.04,
                                                    colors=[(230, 230, 230, 160)],
                                                    draw_order=20.0), static=True)
        r_max = float(self.marker_radius_m.max())
        for i, base in enumerate(self.rover_paths):
            rgb = rover_color(i)
            rec.log(f"{base}/marker", rr.Points2D.from_fields(
                radii=[float(self.marker_radius_m[i])], colors=[rgb], draw_order=40.0), static=True)
            # the name on its own invisible point south of the marker, in white (a label
            # takes its entity's colour, hard to read in the rover's colour)
            rec.log(f"{base}/label", rr.Points2D.from_fields(
                radii=[0.0], colors=[LABEL_RGBA], labels=[self.names[i]], show_labels=True,
                draw_order=50.0), static=True)
            dark = tuple(round(0.6 * c) for c in rgb)
            rec.log(f"{base}/heading", rr.Arrows2D.from_fields(
                colors=[dark], radii=[0.1 * r_max], draw_order=41.0), static=True)
            rec.log(f"{base}/trace", rr.LineStrips2D.from_fields(
                colors=[rgb], radii=[0.06 * r_max], draw_order=30.0), static=True)
            if self._sensed[i]:  # the sensed position, small and pale, beside the true one
                pale = tuple(round(0.5 * c + 127) for c in rgb)
                rec.log(f"{base}/sensed", rr.Points2D.from_fields(
                    radii=[0.04 * r_max], colors=[pale], draw_order=45.0), static=True)
        # series names and colours
        p = PLOTS
        for key, label, rgb in (("v_cmd", "v_0d command (m/s)", (220, 40, 40)),
                                ("v_mission", "mission speed (m/s)", (120, 120, 120)),
                                ("speed_factor", "speed factor lambda (-)", (30, 110, 220))):
            rec.log(f"{p}/commands/speed/{key}", _series(label, rgb), static=True)
        for key, label, rgb in (("omega_cmd", "omega_0d command (rad/s)", (220, 40, 40)),
                                ("omega_mission", "mission turn rate (rad/s)", (120, 120, 120)),
                                ("omega_0", "omega_0 broadcast (rad/s)", (30, 110, 220))):
            rec.log(f"{p}/commands/turn_rate/{key}", _series(label, rgb), static=True)
        rec.log(f"{p}/formation_error/percent", _series("formation error (%)", (220, 40, 40)),
                static=True)
        rec.log(f"{p}/formation_error/perceived_percent",
                _series("as the followers perceive it (%)", (120, 120, 120)), static=True)
        for i, nm in enumerate(self.names):
            rgb = rover_color(i)
            rec.log(f"{p}/force/{_part(nm)}", _series(f"|F| {nm} (N)", rgb), static=True)
            rec.log(f"{p}/speed/{_part(nm)}", _series(f"speed {nm} (m/s)", rgb), static=True)
            rec.log(f"{p}/flags/saturated/{_part(nm)}", _series(f"saturated {nm}", rgb), static=True)
            rec.log(f"{p}/flags/signal/{_part(nm)}", _series(f"signal {nm}", rgb, 3.0), static=True)
        for nm in self.follower_names:
            for q, unit in (("mu", "-"), ("beta", "s/m")):
                base = f"{p}/estimates/{_part(nm)}/{q}"
                for key, label, rgb in ((f"{q}_n_x", f"{q}_n estimate X", _EST_RGB["x"]),
                                        (f"{q}_n_y", f"{q}_n estimate Y", _EST_RGB["y"]),
                                        (f"{q}_0n_x", f"{q}_0n estimate X", _EST_RGB["0x"]),
                                        (f"{q}_0n_y", f"{q}_0n estimate Y", _EST_RGB["0y"]),
                                        (f"true_{q}_n", f"true {q} under {nm}", _EST_RGB["true_n"]),
                                        (f"true_{q}_0", f"true {q} under leader", _EST_RGB["true_0"])):
                    rec.log(f"{base}/{key}", _series(f"{label} ({unit})", rgb), static=True)

    def _blueprint(self, terrain: TerrainMap) -> rrb.Blueprint:
        """Map (left, with the event log below), time series for Figs. 3-6 in tabs (right)."""
        overrides: dict[Any, Any] = {}  # rrb's keys: EntityPath | str
        start = (rrb.TimeRangeBoundary.infinite() if self.trail_s is None
                 else rrb.TimeRangeBoundary.cursor_relative(seconds=-float(self.trail_s)))
        trail = rrb.VisibleTimeRanges(timeline=TIMELINE, start=start,
                                      end=rrb.TimeRangeBoundary.cursor_relative())
        for base in self.rover_paths:
            overrides[f"/{base}/trace"] = trail
        background = _rgba8(KIND_RGBA.get(terrain.default.kind, (0.5, 0.5, 0.5, 1.0)))[:3]
        x0, y0, x1, y1 = self.map_bounds_m
        map_view = rrb.Spatial2DView(origin="/", contents=f"/{MAP}/**",
                                     name=f"Map (X east, Y north, m; ground: {terrain.default.name})",
                                     background=background, overrides=overrides,
                                     # view coordinates: Y flipped below /map
                                     visual_bounds=rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0]))
        events = rrb.TextLogView(origin=f"/{EVENTS}", name="Events")
        p = f"/{PLOTS}"

        def ts(origin: str, name: str) -> rrb.TimeSeriesView:
            return rrb.TimeSeriesView(origin=origin, name=name,
                                      plot_legend=rrb.PlotLegend(corner="RightBottom"))

        figs = rrb.Grid(
            ts(f"{p}/commands/speed", "Fig. 3 leader speed command"),
            ts(f"{p}/commands/turn_rate", "Fig. 3 leader turn-rate command"),
            ts(f"{p}/formation_error", "Fig. 4 formation error (%)"),
            ts(f"{p}/force", "Fig. 5 control force |F| (N)"),
            ts(f"{p}/speed", "Fig. 5 speed (m/s)"),
            ts(f"{p}/flags", "Saturation flags (0/1)"),
            grid_columns=2, name="Figs. 3-5")
        est = []
        for nm in self.follower_names:
            base = f"{p}/estimates/{_part(nm)}"
            est += [ts(f"{base}/mu", f"Fig. 6 {nm}: Coulomb mu"),
                    ts(f"{base}/beta", f"Fig. 6 {nm}: viscous beta (s/m)")]
        tabs: list[Any] = [figs]
        if self.elevated:
            tabs.append(rrb.Spatial3DView(origin=f"/{WORLD}", name="3-D terrain (z up, m)"))
        if est:
            tabs.append(rrb.Grid(*est, grid_columns=2, name="Fig. 6 estimates"))
        right = rrb.Tabs(*tabs, active_tab=0)
        left = rrb.Vertical(map_view, events, row_shares=[5, 1])
        return rrb.Blueprint(
            rrb.Horizontal(left, right, column_shares=[1, 1]),
            rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(timeline=TIMELINE, state="collapsed", play_state="following"),
        )

    # -- blocks ------------------------------------------------------------------------------
    def _rows(self, log: Result, start: int, stop: int) -> np.ndarray:
        """Global indices of the rows of [start, stop) to send (see the module docstring)."""
        t = log.t_s
        if self.stride is None and len(t) >= 2:
            self._dt_row = float(t[1] - t[0])
            if self._dt_row > 0:
                self.stride = max(1, math.ceil(self.min_period_s / self._dt_row - 1e-6))
            else:
                self.stride = 1
        stride = self.stride or 1
        idx = np.arange(start, stop)
        if stride == 1:
            return idx
        keep = (idx + log.row0) % stride == 0  # (every stride-th row of the run)
        lo, hi = max(start - 1, 0), min(stop + 1, len(t))  # one row either side, if there
        flags = np.concatenate([log.saturated[lo:hi], log.signal[lo:hi]], axis=1)
        changed = lo + 1 + np.flatnonzero((flags[1:] != flags[:-1]).any(axis=1))  # row where it flips
        for rows in (changed, changed - 1):
            rows = rows[(rows >= start) & (rows < stop)]
            keep[rows - start] = True
        return idx[keep]

    def write_block(self, log: Result, start: int, stop: int) -> None:
        """Hand rows ``[start, stop)`` of ``log`` to the recording; they are sent with the
        events of their time range once ``send_every_s`` of simulated time has gathered (every
        block when a viewer is spawned), the rest at :meth:`close`."""
        if self._closed:
            raise RuntimeError("RerunSink is closed")
        if not 0 <= start <= stop <= len(log.t_s):
            raise ValueError(f"rows [{start}, {stop}) outside the Result's {len(log.t_s)} rows")
        self._events = log.events
        if stop <= start:
            return
        rows = self._rows(log, start, stop)
        if rows.size:
            self._pending.append(log.take(rows))
        first = float(log.t_s[start]) if self._span is None else self._span[0]
        self._span = (first, float(log.t_s[stop - 1]))
        if self._span[1] - first >= self.send_every_s - 1e-9:
            self._send_pending()

    def _send_pending(self) -> None:
        """Send the rows handed over so far (and the events of their time range)."""
        if self._span is None:
            return
        (t_first, t_last), self._span = self._span, None
        if self._pending:
            self._send_rows(Result.concat(self._pending))
            self._pending = []
        t_start = -math.inf if self._first_block else t_first
        # up to where the next row will be
        self._send_events(self._events or [], t_start, t_last + (self._dt_row or 1e-9))
        self._first_block = False

    def _send_rows(self, log: Result) -> None:
        """Send every row of ``log`` (the rows picked)."""
        rec = self.rec
        time = [_time_column(log.t_s)]
        k = log.t_s.size

        def scalars(path: str, values: np.ndarray) -> None:
            rec.send_columns(path, time, rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))

        xy = log.xy_m  # (k, N, 2)
        psi = log.heading_rad
        prev = xy[0] if self._last_xy is None else self._last_xy
        seg_start = np.concatenate([prev[None], xy[:-1]], axis=0)  # (k, N, 2)
        for i, base in enumerate(self.rover_paths):
            rec.send_columns(f"{base}/marker", time, rr.Points2D.columns(positions=xy[:, i]))
            below = xy[:, i] - [0.0, float(self.marker_radius_m[i]) + self.label_offset_m]
            rec.send_columns(f"{base}/label", time, rr.Points2D.columns(positions=below))
            vec = self.arrow_length_m * np.c_[np.cos(psi[:, i]), np.sin(psi[:, i])]
            rec.send_columns(f"{base}/heading", time,
                             rr.Arrows2D.columns(origins=xy[:, i], vectors=vec))
            strips = np.stack([seg_start[:, i], xy[:, i]], axis=1)  # (k, 2, 2)
            rec.send_columns(f"{base}/trace", time, rr.LineStrips2D.columns(strips=strips))
            if self._sensed[i]:
                rec.send_columns(f"{base}/sensed", time,
                                 rr.Points2D.columns(positions=log.xy_sensed_m[:, i]))
        self._last_xy = xy[-1].copy()
        if self.elevated:  # each rover at its ground height, its centre a radius above
            for i, nm in enumerate(self.names):
                pos = np.c_[xy[:, i], log.z_m[:, i] + self.radius_m[i]]
                rec.send_columns(f"{WORLD}/rovers/{_part(nm)}", time,
                                 rr.Points3D.columns(positions=pos))
        p = PLOTS
        scalars(f"{p}/commands/speed/v_cmd", log.v_cmd_m_s)
        scalars(f"{p}/commands/speed/v_mission", log.v_mission_m_s)
        scalars(f"{p}/commands/speed/speed_factor", log.speed_factor)
        scalars(f"{p}/commands/turn_rate/omega_cmd", log.omega_cmd_rad_s)
        scalars(f"{p}/commands/turn_rate/omega_mission", log.omega_mission_rad_s)
        scalars(f"{p}/commands/turn_rate/omega_0", log.omega_0_rad_s)
        scalars(f"{p}/formation_error/percent", 100.0 * log.formation_error)
        scalars(f"{p}/formation_error/perceived_percent",
                100.0 * log.formation_error_perceived)
        force = np.hypot(log.f_applied_n[:, :, 0], log.f_applied_n[:, :, 1])
        speed = log.speed_m_s()
        for i, nm in enumerate(self.names):
            part = _part(nm)
            scalars(f"{p}/force/{part}", force[:, i])
            scalars(f"{p}/speed/{part}", speed[:, i])
            scalars(f"{p}/flags/saturated/{part}", log.saturated[:, i])
            scalars(f"{p}/flags/signal/{part}", log.signal[:, i])
        theta = log.theta  # (k, F, 4, 2)
        for f, nm in enumerate(self.follower_names):
            for q, (kn, k0), truth in (("mu", (0, 1), log.mu), ("beta", (2, 3), log.beta_s_per_m)):
                base = f"{p}/estimates/{_part(nm)}/{q}"
                scalars(f"{base}/{q}_n_x", theta[:, f, kn, 0])
                scalars(f"{base}/{q}_n_y", theta[:, f, kn, 1])
                scalars(f"{base}/{q}_0n_x", theta[:, f, k0, 0])
                scalars(f"{base}/{q}_0n_y", theta[:, f, k0, 1])
                scalars(f"{base}/true_{q}_n", truth[:, f + 1])
                scalars(f"{base}/true_{q}_0", truth[:, 0])
        self.rows_sent += k

    def _send_events(self, events: list, t_start: float, t_end: float | None) -> None:
        """Send the unsent events with t in [t_start, t_end) (all of them if t_end is None)."""
        picked = [(j, e) for j, e in enumerate(events) if j not in self._events_sent
                  and (t_end is None or t_start <= e.t_s < t_end)]
        if not picked:
            return
        self._events_sent.update(j for j, _ in picked)
        evs = [e for _, e in picked]
        text = [f"{e.kind}: {e.text}" if e.text else f"{e.kind} {e.rover} {e.value:g}" for e in evs]
        level = [_LEVEL.get(e.kind, "INFO") for e in evs]
        self.rec.send_columns(EVENTS, [_time_column(np.array([e.t_s for e in evs]))],
                              rr.TextLog.columns(text=text, level=level))

    def close(self, events: list | None = None) -> None:  # noqa: ARG002 - the log's list is used
        """Send the events not sent yet, flush, and finalise the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._events is not None:
            self._send_pending()
            self._send_events(self._events, -math.inf, None)
        self.rec.flush()
        self.rec.disconnect()  # drops the sinks: the file sink writes its footer and closes
        if self._part is not None and self._part.exists():
            self._part.replace(cast(Path, self.path))  # complete: now under its own name

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
