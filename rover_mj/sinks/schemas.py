"""Protobuf schemas of rover_mj's own MCAP topics, built in code (no protoc step).

Each message is a flat list of (field, type); the FileDescriptorSet embedded in
the MCAP file lets Foxglove, Rerun and the mcap tools decode every field.
See docs/log-format.md for the topics that carry them.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

_T = descriptor_pb2.FieldDescriptorProto
_TYPES = {"double": _T.TYPE_DOUBLE, "bool": _T.TYPE_BOOL, "string": _T.TYPE_STRING,
          "int32": _T.TYPE_INT32}

#: message name -> [(field, type)], in field-number order
MESSAGES: dict[str, list[tuple[str, str]]] = {
    "RoverState": [("t", "double"), ("x", "double"), ("y", "double"), ("vx", "double"),
                   ("vy", "double"), ("speed", "double"), ("heading", "double"),
                   ("mu", "double"), ("beta", "double"), ("zone", "string")],
    "RoverControl": [("fx_desired", "double"), ("fy_desired", "double"), ("fx", "double"),
                     ("fy", "double"), ("force", "double"), ("saturated", "bool"),
                     ("signal", "bool")],
    "Tracking": [("ex", "double"), ("ey", "double"), ("ex_dot", "double"), ("ey_dot", "double"),
                 ("mu_hat_x", "double"), ("mu_hat_y", "double"), ("mu0_hat_x", "double"),
                 ("mu0_hat_y", "double"), ("beta_hat_x", "double"), ("beta_hat_y", "double"),
                 ("beta0_hat_x", "double"), ("beta0_hat_y", "double"), ("estimating", "bool"),
                 ("lyapunov", "double"), ("lyapunov_rate", "double"), ("in_formation", "bool"),
                 ("q_n", "double"), ("q_s", "double")],
    "LeaderCommand": [("v_desired", "double"), ("omega_desired", "double"),
                      ("heading_desired", "double"), ("v_mission", "double"),
                      ("omega_mission", "double"), ("speed_adapted", "bool"),
                      ("speed_factor", "double"), ("phase", "string"), ("phase_index", "int32")],
    "FormationError": [("value", "double")],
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
