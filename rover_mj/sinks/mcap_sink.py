"""MCAP archive of a run: protobuf messages with their schemas embedded (docs/log-format.md).

:class:`McapSink` consumes blocks of rows of a :class:`~rover_mj.sim.Result` as the
loop produces them. It writes to ``<path>.part``, flushes a chunk after every
block (so a killed run loses at most one block, 1 s of simulated time by default)
and renames to ``<path>`` when closed; :func:`recover` turns a truncated file into
a valid, indexed one. :func:`read_archive` reads an archive back.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.TriangleListPrimitive_pb2 import TriangleListPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from ..errors import OutputError
from ..inputs import resolved_inputs
from ..metrics import hull_radii
from .schemas import (
    MESSAGES,
    Clearance,
    FixedEncoder,
    FleetEvent,
    FormationError,
    LeaderCommand,
    RoverControl,
    RoverState,
    Tracking,
    field_bytes,
    poses_in_frame,
)

METADATA_NAME = "rover_mj"
#: the archive is fsynced at most this often (wall seconds) while a run writes it, and at
#: its close. Every block is flushed to the kernel (a chunk each), which is what a killed
#: process needs: SIGKILL loses at most the block being written. The fsync guards against
#: the machine itself stopping (power, kernel), and costs ~0.8 ms a call here (0.6x the
#: paper mission's bare mj_step time when it ran after every simulated second)
FSYNC_EVERY_S = 1.0
#: the /terrain/map mesh of a map with elevation has this many cells along its longer side
#: (~10 000 vertices, ~1 MB once per archive)
MESH_CELLS = 100


def archive_stride(rate_hz: float, row_dt_s: float) -> int:
    """The archive writes every this many rows (rows ``row_dt_s`` apart) for ``rate_hz``."""
    return max(1, int(round(1.0 / (rate_hz * row_dt_s)))) if rate_hz > 0 else 1


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _stamp(t_s: float) -> Timestamp:
    ns = _ns(t_s)
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def terrain_scene(terrain: Any) -> SceneUpdate:
    """The terrain map as a foxglove.SceneUpdate: filled zones and their labels."""
    from ..world import KIND_RGBA, triangulate

    update = SceneUpdate()
    elev = terrain.elevation
    if elev is not None:  # the ground as a mesh coloured by zone, in place of the flat fills
        from ..terrain_mesh import terrain_mesh

        verts, tris, colors = terrain_mesh(terrain, MESH_CELLS)
        ent = SceneEntity(frame_id="world", id="terrain/elevation", frame_locked=False)
        mesh = TriangleListPrimitive()
        mesh.points.extend(Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in verts)
        mesh.colors.extend(Color(r=float(r), g=float(g), b=float(b), a=float(a))
                           for r, g, b, a in colors)
        mesh.indices.extend(int(i) for i in tris.ravel())
        ent.triangles.append(mesh)
        update.entities.append(ent)
    labelled = terrain.labelled_zones()
    for i, zone in enumerate(terrain.zones):
        poly = zone.outline_m()
        r, g, b, _ = KIND_RGBA.get(zone.kind, (0.5, 0.5, 0.5, 1.0))
        ent = SceneEntity(frame_id="world", id=f"zone/{zone.name}", frame_locked=False)
        cx, cy = poly.mean(axis=0)
        if elev is None:
            tri = TriangleListPrimitive(color=Color(r=r, g=g, b=b, a=0.8))
            z = 0.001 * (i + 1)
            for a, bb, c in triangulate(poly):
                for k in (a, bb, c):
                    tri.points.append(Point3(x=float(poly[k, 0]), y=float(poly[k, 1]), z=z))
            ent.triangles.append(tri)
        top = 0.5 + (float(elev.at(np.array([[cx, cy]]))[0][0]) if elev is not None else 0.0)
        if i not in labelled:
            update.entities.append(ent)
            continue
        ent.texts.append(TextPrimitive(
            pose=Pose(position=Vector3(x=float(cx), y=float(cy), z=top),
                      orientation=Quaternion(w=1.0)),
            billboard=True, font_size=14.0, scale_invariant=True,
            color=Color(r=1.0, g=1.0, b=1.0, a=1.0), text=f"{zone.name} ({zone.kind})"))
        update.entities.append(ent)
    return update


class McapSink:
    """Writes a run's records to an MCAP archive, in blocks.

    Args:
        path: final file name; data goes to ``<path>.part`` until :meth:`close`.
        scenario: the run's Scenario (resolved, archived as JSON metadata).
        terrain: its TerrainMap (archived, and drawn on ``/terrain/map``).
        names: rover names (index 0 = leader).
        world_xml: the compiled world as MJCF (attachment ``model.xml``).
        dt_s, log_every: time step and the Result's row stride, to decimate.
        rate_hz: continuous signals are written at this rate (>= 100 Hz by default);
            saturation and signal changes are written at the exact step they happen.
    """

    def __init__(self, path: str | Path, scenario: Any, terrain: Any, names: tuple[str, ...],
                 world_xml: str, dt_s: float, log_every: int = 1, rate_hz: float = 100.0,
                 seed: int = 0, extra_metadata: dict[str, str] | None = None) -> None:
        from .. import __version__
        from ..config import to_dict

        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + ".part")
        self.names = names
        self.nf = len(names) - 1
        row_dt = dt_s * log_every
        self.decim = archive_stride(rate_hz, row_dt)
        import foxglove

        # foxglove-sdk's writer (compiled; ~4x less per message than the pure-Python mcap
        # writer, benchmarks/bench_logging.py), in a context of its own: nothing else a
        # process logs reaches this file
        self._ctx = foxglove.Context()
        opts = foxglove.mcap.MCAPWriteOptions(
            compression=foxglove.mcap.MCAPCompression.Zstd, profile="",
            chunk_size=4 * 1024 * 1024, compression_threads=0)
        self._w = foxglove.open_mcap(str(self.part), allow_overwrite=True, context=self._ctx,
                                     writer_options=opts)
        self._fd = os.open(self.part, os.O_RDONLY)  # to fsync the blocks the writer flushed
        self._synced_at = time.monotonic()
        self._closed = False
        self._channels: dict[str, Any] = {}
        self._schemas: dict[str, Any] = {}
        self._enc: dict[str, FixedEncoder] | None = None
        self._zones: dict[tuple, list[bytes]] = {}
        self._phases: dict[int, bytes] = {}
        self._events_written = 0
        self._terrain = terrain
        self._radius = hull_radii(scenario)
        import mujoco

        scen = to_dict(scenario)
        scen.pop("source", None)  # archived separately as scenario_source
        meta = {
            "package": "rover_mj", "version": __version__, "mujoco_version": mujoco.__version__,
            "seed": str(seed), "scenario_json": json.dumps(scen, sort_keys=True),
            "terrain_json": json.dumps(terrain.to_dict(), sort_keys=True),
            "scenario_source": str(scenario.source), "dt_s": repr(dt_s),
            "g_m_s2": repr(scenario.physics.g_m_s2), "rovers": json.dumps(list(names)),
            "created_unix_s": str(int(time.time())),
        }
        meta.update(extra_metadata or {})
        self._w.write_metadata(METADATA_NAME, meta)
        now = time.time_ns()
        self._attach(now, "model.xml", "application/xml", world_xml.encode())
        # the run's inputs, self-contained: `rover-mj rerun` rebuilds the run from them alone
        for name, data in resolved_inputs(scenario, terrain).items():
            kind = "application/toml" if name.endswith(".toml") else "application/octet-stream"
            self._attach(now, name, "application/xml" if name.endswith(".xml") else kind, data)
        self._write("/terrain/map", terrain_scene(terrain), 0.0)
        self._w.flush()

    def _attach(self, t_ns: int, name: str, media_type: str, data: bytes) -> None:
        self._w.attach(log_time=0, create_time=t_ns, name=name, media_type=media_type, data=data)

    def _write(self, topic: str, msg: Any, t_s: float) -> None:
        self._channel(topic, type(msg)).log(msg.SerializeToString(), _ns(t_s), None)

    def _channel(self, topic: str, cls: Any) -> Any:
        """The (compiled) channel of ``topic``, made on first use with ``cls``'s schema."""
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove

            name = cls.DESCRIPTOR.full_name
            if name not in self._schemas:  # protobuf schemas embedded as FileDescriptorSets
                self._schemas[name] = foxglove.Schema(
                    name=name, encoding="protobuf",
                    data=build_file_descriptor_set(cls).SerializeToString())
            ch = foxglove.Channel(topic, schema=self._schemas[name],
                                  message_encoding=MessageEncoding.Protobuf, context=self._ctx)
            self._channels[topic] = ch = ch.base  # the compiled channel (bytes in, no checks)
        return ch

    def rows(self, log: Any, start: int, stop: int) -> np.ndarray:
        """Row indices of [start, stop) to write: every ``decim``-th, plus every row where a
        saturation flag or signal changes (exact decisions)."""
        idx = np.arange(start, stop)
        keep = (idx + log.row0) % self.decim == 0  # (every decim-th row of the run)
        if stop > start:
            lo = max(start - 1, 0)
            flags = np.concatenate([log.saturated[lo:stop], log.signal[lo:stop]], axis=1)
            changed = np.zeros(stop - lo, dtype=bool)
            changed[1:] = (flags[1:] != flags[:-1]).any(axis=1)
            keep |= changed[start - lo:]
        return idx[keep]

    def write_block(self, log: Any, start: int, stop: int) -> None:
        """Write rows [start, stop) of ``log`` and flush them to disk as a chunk.

        rover_mj's own messages are encoded for the whole block at once from the arrays
        (schemas.FixedEncoder: the same fields and values as protobuf's encoder, zeros
        written out); the Foxglove poses go through protobuf."""
        names, nf, n = self.names, self.nf, len(self.names)
        zn = log.zone_names
        rows = self.rows(log, start, stop)
        k = rows.size
        if k:
            enc = self._encoders()
            t_rows = log.t_s[rows]
            ns = [_ns(t) for t in t_rows.tolist()]
            rep = np.repeat(t_rows, n)  # rows x rovers, row-major
            xy, v = log.xy_m[rows].reshape(-1, 2), log.v_m_s[rows].reshape(-1, 2)
            xs, vs = log.xy_sensed_m[rows].reshape(-1, 2), log.v_sensed_m_s[rows].reshape(-1, 2)
            fd, fa = log.f_desired_n[rows].reshape(-1, 2), log.f_applied_n[rows].reshape(-1, 2)
            state = enc["state"].encode({
                "t": rep, "x": xy[:, 0], "y": xy[:, 1], "vx": v[:, 0], "vy": v[:, 1],
                "speed": np.hypot(v[:, 0], v[:, 1]), "heading": log.heading_rad[rows].ravel(),
                "mu": log.mu[rows].ravel(), "beta": log.beta_s_per_m[rows].ravel(),
                "x_sensed": xs[:, 0], "y_sensed": xs[:, 1], "vx_sensed": vs[:, 0],
                "vy_sensed": vs[:, 1], "z": log.z_m[rows].ravel()})
            zones = log.zone[rows].ravel().tolist()
            zone_tail = self._zone_bytes(zn)
            control = enc["control"].encode({
                "fx_desired": fd[:, 0], "fy_desired": fd[:, 1], "fx": fa[:, 0], "fy": fa[:, 1],
                "force": np.hypot(fa[:, 0], fa[:, 1]), "saturated": log.saturated[rows].ravel(),
                "signal": log.signal[rows].ravel()})
            th = log.theta[rows].reshape(-1, 4, 2)
            e, ed = log.e_m[rows].reshape(-1, 2), log.e_dot_m_s[rows].reshape(-1, 2)
            sh = log.slope_hat[rows].reshape(-1, 2)
            tracking = enc["tracking"].encode({
                "ex": e[:, 0], "ey": e[:, 1], "ex_dot": ed[:, 0], "ey_dot": ed[:, 1],
                "mu_hat_x": th[:, 0, 0], "mu_hat_y": th[:, 0, 1], "mu0_hat_x": th[:, 1, 0],
                "mu0_hat_y": th[:, 1, 1], "beta_hat_x": th[:, 2, 0], "beta_hat_y": th[:, 2, 1],
                "beta0_hat_x": th[:, 3, 0], "beta0_hat_y": th[:, 3, 1],
                "estimating": log.estimating[rows].ravel(), "lyapunov": log.lyapunov[rows].ravel(),
                "lyapunov_rate": log.lyapunov_rate[rows].ravel(),
                "in_formation": log.in_formation[rows].ravel(), "q_n": log.q_n_m[rows].ravel(),
                "q_s": log.q_s_m[rows].ravel(), "slope_hat_x": sh[:, 0],
                "slope_hat_y": sh[:, 1]}) if nf else []
            lam = log.speed_factor[rows]
            command = enc["command"].encode({
                "v_desired": log.v_cmd_m_s[rows], "omega_desired": log.omega_cmd_rad_s[rows],
                "heading_desired": log.psi_cmd_rad[rows], "v_mission": log.v_mission_m_s[rows],
                "omega_mission": log.omega_mission_rad_s[rows], "speed_adapted": lam < 1.0,
                "speed_factor": lam, "omega_0": log.omega_0_rad_s[rows],
                "route_s": log.route_s_m[rows], "cross_track": log.cross_track_m[rows]})
            phases = log.phase[rows].tolist()
            kinds = getattr(log, "phase_kinds", {})
            error = enc["error"].encode({"value": log.formation_error[rows],
                                         "perceived": log.formation_error_perceived[rows]})
            xy_r = log.xy_m[rows]
            poses = poses_in_frame(ns, xy_r[..., 0], xy_r[..., 1], log.z_m[rows],
                                   log.heading_rad[rows])  # (z: the ground's height, 0 if flat)
            state = [m + zone_tail[z] for m, z in zip(state, zones, strict=True)]
            command = [m + self._phase_bytes(kinds, ph) for m, ph in zip(command, phases,
                                                                          strict=True)]
            # (the compiled channels' log methods, looked up once a block)
            put_state = [self._channel(f"/rovers/{nm}/state", RoverState).log for nm in names]
            put_control = [self._channel(f"/rovers/{nm}/control", RoverControl).log
                           for nm in names]
            put_track = [self._channel(f"/rovers/{nm}/tracking", Tracking).log
                         for nm in names[1:]]
            put_cmd = self._channel("/leader/command", LeaderCommand).log
            put_err = self._channel("/fleet/formation_error", FormationError).log
            put_poses = self._channel("/rovers/poses", PosesInFrame).log
            for r in range(k):  # (in time order, each row's messages together, as before)
                when, j, jf = ns[r], r * n, r * nf
                for i in range(n):
                    put_state[i](state[j + i], when, None)
                    put_control[i](control[j + i], when, None)
                for f in range(nf):
                    put_track[f](tracking[jf + f], when, None)
                put_cmd(command[r], when, None)
                put_err(error[r], when, None)
                put_poses(poses[r], when, None)
        t_end = float(log.t_s[stop - 1]) if stop > 0 else 0.0
        self._write_clearance(log, start, stop)
        self.write_events(log.events, t_end)
        try:
            self._w.flush()  # a chunk per block: a killed run loses at most this block
            now = time.monotonic()
            if now - self._synced_at >= FSYNC_EVERY_S:  # (a stopped machine: <= 1 s wall)
                os.fsync(self._fd)
                self._synced_at = now
        except (OSError, RuntimeError) as exc:  # (foxglove's writer raises RuntimeError)
            raise OutputError(self.part, f"writing the archive failed at t = {t_end:.3f} s: "
                              f"{exc}; `rover-mj recover` keeps the blocks before") from exc

    def _write_clearance(self, log: Any, start: int, stop: int) -> None:
        """``/rovers/<name>/clearance``: each rover's smallest clearance to the obstacles over
        the block, every row counted (not only the written ones), stamped at its time."""
        smallest = self._terrain.smallest_clearance(log.xy_m[start:stop], self._radius)
        for i, (c, obstacle, j) in enumerate(smallest):  # (none without obstacles)
            t = float(log.t_s[start + j])
            self._write(f"/rovers/{self.names[i]}/clearance", Clearance(clearance=c, t_min=t,
                                                               obstacle=obstacle), t)

    def _encoders(self) -> dict[str, FixedEncoder]:
        if self._enc is None:
            def fixed(name: str) -> FixedEncoder:
                return FixedEncoder(name, [f for f, k in MESSAGES[name] if k in ("double", "bool")])

            self._enc = {"state": fixed("RoverState"), "control": fixed("RoverControl"),
                         "tracking": fixed("Tracking"), "command": fixed("LeaderCommand"),
                         "error": fixed("FormationError")}
        return self._enc

    def _zone_bytes(self, zone_names: tuple) -> list[bytes]:
        """The zone field of RoverState per zone index (names, or the index as text)."""
        key = tuple(zone_names)
        if key not in self._zones:
            labels = list(zone_names) or [str(z) for z in range(256)]  # unnamed: the index
            self._zones[key] = [field_bytes("RoverState", "zone", z) for z in labels]
        return self._zones[key]

    def _phase_bytes(self, kinds: dict, phase: int) -> bytes:
        """LeaderCommand's phase name and index fields."""
        out = self._phases.get(phase)
        if out is None:
            out = (field_bytes("LeaderCommand", "phase", kinds.get(phase, str(phase)))
                   + field_bytes("LeaderCommand", "phase_index", phase))
            self._phases[phase] = out
        return out

    def write_events(self, events: list, t_until: float = math.inf) -> None:
        """Write the events not yet written with t <= t_until (exact times)."""
        k = self._events_written
        while k < len(events) and events[k].t_s <= t_until:
            e = events[k]
            self._write("/fleet/events", FleetEvent(kind=e.kind, rover=e.rover, value=e.value,
                                                    text=e.text), e.t_s)
            k += 1
        self._events_written = k

    def close(self, events: list | None = None) -> Path:
        """Write the remaining events, finish the file (index, footer) and rename it."""
        if self._closed:
            return self.path
        if events is not None:
            self.write_events(events)
        for ch in self._channels.values():
            ch.close()  # (foxglove's BaseChannel)
        self._w.close()
        os.fsync(self._fd)
        os.close(self._fd)
        self._closed = True
        self.part.replace(self.path)
        return self.path


# -- reading back -------------------------------------------------------------------------
@dataclass
class Archive:
    """An MCAP archive read back: metadata, attachments and decoded messages per topic."""

    metadata: dict[str, str]
    attachments: dict[str, bytes]
    topics: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # (log_time ns, msg)

    def scenario_dict(self) -> dict:
        """The fully resolved scenario as archived."""
        return json.loads(self.metadata["scenario_json"])

    def terrain_dict(self) -> dict:
        return json.loads(self.metadata["terrain_json"])


def read_inputs(path: str | Path) -> tuple[dict[str, str], dict[str, bytes]]:
    """An archive's metadata and attachments only (no messages are decoded)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        meta = next((dict(m.metadata) for m in reader.iter_metadata() if m.name == METADATA_NAME),
                    {})
        return meta, {a.name: a.data for a in reader.iter_attachments()}


def read_archive(path: str | Path) -> Archive:
    """Read an MCAP archive with the mcap reader and the protobuf decoder."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        meta: dict[str, str] = {}
        for m in reader.iter_metadata():
            if m.name == METADATA_NAME:
                meta = dict(m.metadata)
        att = {a.name: a.data for a in reader.iter_attachments()}
        arch = Archive(meta, att)
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            arch.topics.setdefault(channel.topic, []).append((message.log_time, decoded))
    return arch


def recover(broken: str | Path, fixed: str | Path) -> int:
    """Copy every complete record of a truncated MCAP file into a valid, indexed one.

    Returns the number of messages recovered.
    """
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    fixed = Path(fixed)
    part = fixed.with_name(fixed.name + ".part")
    count = 0
    with open(broken, "rb") as src, open(part, "wb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="rover_mj recover")
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}

        def handle(rec: Any) -> None:
            nonlocal count
            if isinstance(rec, Schema):
                if rec.id not in schema_map:
                    schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channel_map and rec.schema_id in schema_map:
                    channel_map[rec.id] = w.register_channel(
                        rec.topic, rec.message_encoding, schema_map[rec.schema_id], rec.metadata)
            elif isinstance(rec, Message):
                if rec.channel_id in channel_map:
                    w.add_message(channel_map[rec.channel_id], rec.log_time, rec.data,
                                  rec.publish_time, rec.sequence)
                    count += 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)

        try:
            for rec in StreamReader(src, skip_magic=False).records:
                if isinstance(rec, Chunk):
                    try:
                        for sub in breakup_chunk(rec, validate_crc=True):
                            handle(sub)
                    except Exception:  # noqa: BLE001 - a damaged last chunk: stop here
                        break
                else:
                    handle(rec)
        except (McapError, EOFError, ValueError, OSError, Exception):  # noqa: BLE001
            pass  # truncated: everything complete so far is kept
        w.finish()
    part.replace(fixed)
    return count
