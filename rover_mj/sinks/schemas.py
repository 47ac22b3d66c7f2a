"""Protobuf schemas of rover_mj's own MCAP topics, built in code (no protoc step).

Each message is a flat list of (field, type); the FileDescriptorSet embedded in
the MCAP file lets Foxglove, Rerun and the mcap tools decode every field.
See docs/log-format.md for the topics that carry them.
"""

from __future__ import annotations

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

_T = descriptor_pb2.FieldDescriptorProto
_TYPES = {"double": _T.TYPE_DOUBLE, "bool": _T.TYPE_BOOL, "string": _T.TYPE_STRING,
          "int32": _T.TYPE_INT32}

#: message name -> [(field, type)], in field-number order
MESSAGES: dict[str, list[tuple[str, str]]] = {
    "RoverState": [("t", "double"), ("x", "double"), ("y", "double"), ("vx", "double"),
                   ("vy", "double"), ("speed", "double"), ("heading", "double"),
                   ("mu", "double"), ("beta", "double"), ("zone", "string"),
                   ("x_sensed", "double"), ("y_sensed", "double"), ("vx_sensed", "double"),
                   ("vy_sensed", "double"), ("z", "double")],
    "RoverControl": [("fx_desired", "double"), ("fy_desired", "double"), ("fx", "double"),
                     ("fy", "double"), ("force", "double"), ("saturated", "bool"),
                     ("signal", "bool")],
    "Tracking": [("ex", "double"), ("ey", "double"), ("ex_dot", "double"), ("ey_dot", "double"),
                 ("mu_hat_x", "double"), ("mu_hat_y", "double"), ("mu0_hat_x", "double"),
                 ("mu0_hat_y", "double"), ("beta_hat_x", "double"), ("beta_hat_y", "double"),
                 ("beta0_hat_x", "double"), ("beta0_hat_y", "double"), ("estimating", "bool"),
                 ("lyapunov", "double"), ("lyapunov_rate", "double"), ("in_formation", "bool"),
                 ("q_n", "double"), ("q_s", "double"), ("slope_hat_x", "double"),
                 ("slope_hat_y", "double")],
    "LeaderCommand": [("v_desired", "double"), ("omega_desired", "double"),
                      ("heading_desired", "double"), ("v_mission", "double"),
                      ("omega_mission", "double"), ("speed_adapted", "bool"),
                      ("speed_factor", "double"), ("phase", "string"), ("phase_index", "int32"),
                      ("omega_0", "double"), ("route_s", "double"), ("cross_track", "double")],
    "FormationError": [("value", "double"), ("perceived", "double")],
    "Clearance": [("clearance", "double"), ("t_min", "double"), ("obstacle", "string")],
    "FleetEvent": [("kind", "string"), ("rover", "string"), ("value", "double"),
                   ("text", "string")],
}


def _build() -> dict[str, type]:
    fdp = descriptor_pb2.FileDescriptorProto(name="rover_mj.proto", package="rover_mj",
                                             syntax="proto3")
    for name, fields in MESSAGES.items():
        msg = fdp.message_type.add(name=name)
        for i, (fname, ftype) in enumerate(fields, start=1):
            msg.field.add(name=fname, number=i, type=_TYPES[ftype], label=_T.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return {name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"rover_mj.{name}"))
            for name in MESSAGES}


CLASSES = _build()
RoverState = CLASSES["RoverState"]
RoverControl = CLASSES["RoverControl"]
Tracking = CLASSES["Tracking"]
LeaderCommand = CLASSES["LeaderCommand"]
FormationError = CLASSES["FormationError"]
FleetEvent = CLASSES["FleetEvent"]
Clearance = CLASSES["Clearance"]


# -- encoding many messages at once ------------------------------------------------------
#: protobuf wire types of the field types (varint, 64-bit, length-delimited)
_WIRE = {"double": 1, "bool": 0, "int32": 0, "string": 2}


def _varint(value: int) -> bytes:
    """Protobuf varint of ``value`` (an int32 below 0 takes ten bytes, as protobuf has it)."""
    value &= (1 << 64) - 1
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def field_bytes(message: str, field: str, value) -> bytes:
    """One field of ``message`` as protobuf bytes (tag and value): for the string and int32
    fields, whose values come from small tables (zone names, phases)."""
    names = [f for f, _ in MESSAGES[message]]
    number, kind = names.index(field) + 1, dict(MESSAGES[message])[field]
    tag = _varint((number << 3) | _WIRE[kind])
    if kind == "string":
        data = str(value).encode()
        return tag + _varint(len(data)) + data
    if kind == "int32":
        return tag + _varint(int(value))
    raise ValueError(f"{message}.{field} is {kind}: encode it with FixedEncoder")


class FixedEncoder:
    """The double and bool fields of a message, encoded for many messages at once.

    Every listed field is written, zeros included (proto3 may leave those out; a decoder
    reads the same values either way), so each message has the same length and a block of
    messages is one numpy structured array: ``encode(columns)`` returns one ``bytes`` per
    row, to which the caller appends any string or int32 fields (:func:`field_bytes`).
    """

    def __init__(self, message: str, fields: list[str]) -> None:
        kinds = dict(MESSAGES[message])
        names = [f for f, _ in MESSAGES[message]]
        self.fields = fields
        layout, self._tags = [], {}
        for f in fields:
            kind = kinds[f]
            if kind not in ("double", "bool"):
                raise ValueError(f"{message}.{f} is {kind}, not double or bool")
            tag = _varint(((names.index(f) + 1) << 3) | _WIRE[kind])
            layout.append((f"tag_{f}", f"V{len(tag)}"))
            layout.append((f, "<f8" if kind == "double" else "u1"))
            self._tags[f] = tag
        self.dtype = np.dtype(layout)  # packed: no padding between the fields

    def encode(self, columns: dict[str, np.ndarray]) -> list[bytes]:
        """One message per row; ``columns``: field -> (R,) values."""
        rows = len(next(iter(columns.values())))
        arr = np.empty(rows, dtype=self.dtype)
        for f in self.fields:
            arr[f"tag_{f}"] = np.frombuffer(self._tags[f], dtype=f"V{len(self._tags[f])}")[0]
            arr[f] = columns[f]
        buf, size = arr.tobytes(), self.dtype.itemsize
        return [buf[i * size:(i + 1) * size] for i in range(rows)]


#: one ``foxglove.PosesInFrame.poses`` entry, every field written: field 3 (a Pose of 67
#: bytes: position = Vector3 {x, y, z} as field 1, orientation = Quaternion {x, y, z, w} as
#: field 2; doubles are fields 1.. with wire type 1)
_POSE_ENTRY = np.dtype([("tag", "V2"), ("tag_pos", "V2"), ("tag_px", "V1"), ("px", "<f8"),
                        ("tag_py", "V1"), ("py", "<f8"), ("tag_pz", "V1"), ("pz", "<f8"),
                        ("tag_ori", "V2"), ("tag_qx", "V1"), ("qx", "<f8"), ("tag_qy", "V1"),
                        ("qy", "<f8"), ("tag_qz", "V1"), ("qz", "<f8"), ("tag_qw", "V1"),
                        ("qw", "<f8")])
_POSE_TAGS = {"tag": b"\x1a\x43", "tag_pos": b"\x0a\x1b", "tag_px": b"\x09", "tag_py": b"\x11",
              "tag_pz": b"\x19", "tag_ori": b"\x12\x24", "tag_qx": b"\x09", "tag_qy": b"\x11",
              "tag_qz": b"\x19", "tag_qw": b"\x21"}


def poses_in_frame(t_ns: list[int], x: np.ndarray, y: np.ndarray, z: np.ndarray,
                   heading_rad: np.ndarray, frame_id: str = "world") -> list[bytes]:
    """``foxglove.PosesInFrame`` messages, one per row: the rovers' poses (rows, N) at
    ``(x, y, z)`` (m) with the orientation a rotation by ``heading_rad`` about +Z, stamped
    ``t_ns``. The same values protobuf's encoder gives, with every field written (zeros
    too), encoded for all rows at once (protobuf's objects cost ~35 us a row of 3)."""
    rows, n = heading_rad.shape
    arr = np.empty(rows * n, dtype=_POSE_ENTRY)
    for name, tag in _POSE_TAGS.items():
        arr[name] = np.frombuffer(tag, dtype=f"V{len(tag)}")[0]
    half = heading_rad.ravel() / 2.0
    arr["px"], arr["py"], arr["pz"] = x.ravel(), y.ravel(), z.ravel()
    arr["qx"], arr["qy"], arr["qz"], arr["qw"] = 0.0, 0.0, np.sin(half), np.cos(half)
    buf, size = arr.tobytes(), n * _POSE_ENTRY.itemsize
    frame = field_bytes_raw(2, frame_id.encode())
    sec, nanos = np.divmod(np.asarray(t_ns, dtype=np.int64), 1_000_000_000)
    head = _timestamp_fields(sec, nanos)
    return [b"\x0a" + bytes((len(h),)) + h + frame + buf[r * size:(r + 1) * size]
            for r, h in enumerate(head)]


def _timestamp_fields(sec: np.ndarray, nanos: np.ndarray) -> list[bytes]:
    """google.protobuf.Timestamp's fields (seconds = 1, nanos = 2, varints, zeros left out
    as protobuf leaves them) for each row: 0 <= sec < 2**63, 0 <= nanos < 10**9."""
    rows = sec.shape[0]
    out = np.zeros((rows, 22), dtype=np.uint8)  # (two tags and two varints of <= 10 bytes)
    used = np.zeros(rows, dtype=np.int64)
    for tag, value in ((0x08, sec.astype(np.uint64)), (0x10, nanos.astype(np.uint64))):
        on = value != 0
        out[on, used[on]] = tag
        used += on
        more = on.copy()
        while more.any():  # (seven bits a byte, the high bit set on all but the last)
            rest = value >> np.uint64(7)
            byte = (value & np.uint64(0x7F)).astype(np.uint8) | np.where(rest != 0, 0x80, 0).astype(np.uint8)
            out[more, used[more]] = byte[more]
            used += more
            value, more = rest, more & (rest != 0)
    flat = out.tobytes()
    return [flat[r * 22:r * 22 + used[r]] for r in range(rows)]


def field_bytes_raw(number: int, data: bytes) -> bytes:
    """A length-delimited field ``number`` holding ``data``."""
    return _varint((number << 3) | 2) + _varint(len(data)) + data
