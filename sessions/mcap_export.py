"""A session's telemetry as an MCAP file, for the tools researchers already use (Foxglove,
Rerun, PlotJuggler read MCAP).

One channel per signal group, each message one JSON object with a JSON schema whose every
field is described with its unit, stamped with the loop clock in integer nanoseconds (``t_ns``
of :mod:`sessions.clinical_units`: the tick count × the loop period, never float32 seconds;
log and publish time):

* ``/exotutor/clinical`` (schema version 2): the screen's and the report's units and names,
  ``t_ns``, ``step``, ``phase_pct``, ``subphase`` and per joint ``deg``, ``ref_deg``,
  ``vel_deg_s``, ``tau_command_nm``, ``tau_robot_nm``, ``tau_user_nm`` (clinical signs),
  ``robot_stiffness_nm_per_rad``, ``robot_damping_nms_per_rad``: the channel to read;
* ``/exotutor/gait``: ``step``, ``tick``, ``phase`` (fraction of the stride), ``subphase``,
  and since version 2 ``phase_pct`` and ``t_ns``;
* ``/exotutor/angles``: per joint ``q_rad`` (measured) and ``q_desired_rad``;
* ``/exotutor/velocities``: per joint ``qd_rad_s``;
* ``/exotutor/torques``: per joint ``tau_command_nm``, ``tau_robot_nm``, ``tau_user_estimate_nm``;
* ``/exotutor/impedance``: per joint ``robot_stiffness_nm_per_rad``, ``robot_damping_nms_per_rad``;
* ``/exotutor/step_metrics``: one message per stored step metric (step, sub-phase, joint),
  stamped at the sub-phase's start;
* ``/exotutor/safety``: one message per safety event.

Joints are those the session's exoskeleton has; the channels other than ``clinical`` keep the
model convention of the store (:mod:`sessions.models`) and their version-1 keys, so tools
written against them keep working; counters (``step``, ``tick``, ``subphase``) are integers;
a value the loop did not have (NaN) is ``null``. The ``session`` metadata record carries
``schema_version``. The file is
written chunk by chunk from the database (a stored chunk at a time, never the whole session
in memory) into any binary stream.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.runtime.telemetry import PACKED_COLUMNS
from sessions.clinical_units import (
    INTEGER_FIELDS,
    JOINT_UNITS,
    MODEL_UNITS,
    SCALAR_UNITS,
    SCHEMA_VERSION,
    LoopClock,
    clinical_block,
)
from sessions.models import SafetyEvent, StepMetric
from sessions.progress import present_joints
from sessions.repository import get_session, software_version
from sessions.telemetry import iter_chunks

TOPIC_PREFIX = "/exotutor"
PROFILE = ""  # no ROS profile: plain JSON messages


@dataclass(frozen=True, slots=True)
class SignalGroup:
    """One telemetry channel: its topic, and the per-joint and scalar fields it carries."""

    name: str
    joint_fields: tuple[str, ...] = ()
    scalar_fields: tuple[str, ...] = ()
    description: str = ""

    @property
    def topic(self) -> str:
        return f"{TOPIC_PREFIX}/{self.name}"


CLINICAL = SignalGroup(
    "clinical",
    tuple(JOINT_UNITS),
    ("t_ns", "step", "phase_pct", "subphase"),
    description="a frame in clinical units: degrees, clinical signs, phase in %, loop time in ns",
)
"""The channel in the screen's and the report's convention (:mod:`sessions.clinical_units`)."""

GROUPS: tuple[SignalGroup, ...] = (
    SignalGroup(
        "gait",
        scalar_fields=("step", "tick", "phase", "subphase", "phase_pct", "t_ns"),
        description="where in the gait the loop was: step, tick in the swing, stride phase",
    ),
    SignalGroup(
        "angles", ("q_rad", "q_desired_rad"), description="joint angles, rad, model convention"
    ),
    SignalGroup(
        "velocities", ("qd_rad_s",), description="joint velocities, rad/s, model convention"
    ),
    SignalGroup(
        "torques",
        ("tau_command_nm", "tau_robot_nm", "tau_user_estimate_nm"),
        description="commanded and delivered robot torque, estimated patient torque, N·m, "
        "model signs",
    ),
    SignalGroup(
        "impedance",
        ("robot_stiffness_nm_per_rad", "robot_damping_nms_per_rad"),
        description="the robot's impedance in force, N·m/rad and N·m·s/rad",
    ),
)
"""The telemetry channels, in the order they are registered."""

STEP_METRIC_FIELDS = (
    "step",
    "subphase",
    "joint",
    "samples",
    "t_start_s",
    "e_rms_deg",
    "tau_user_rms_nm",
    "tau_robot_rms_nm",
    "robot_stiffness_nm_per_rad",
    "robot_damping_nms_per_rad",
    "patient_stiffness_nm_per_rad",
    "patient_damping_nms_per_rad",
)
SAFETY_FIELDS = ("t_s", "kind", "joint", "value", "limit", "message")
STEP_METRICS_TOPIC = f"{TOPIC_PREFIX}/step_metrics"
SAFETY_TOPIC = f"{TOPIC_PREFIX}/safety"

_NUMBER = {"type": ["number", "null"]}
_INTEGER = {"type": ["integer", "null"]}
STEP_METRIC_UNITS = {
    "step": "gait cycle, integer",
    "subphase": "1 early swing, 2 late swing (integer)",
    "joint": "hip, knee or ankle",
    "samples": "ticks in the sub-phase, integer",
    "t_start_s": "loop time at the sub-phase's start, s",
    "e_rms_deg": "RMS tracking error over the sub-phase, degrees",
    "tau_user_rms_nm": "RMS patient torque, N·m",
    "tau_robot_rms_nm": "RMS robot torque, N·m",
    "robot_stiffness_nm_per_rad": "mean robot stiffness, N·m/rad",
    "robot_damping_nms_per_rad": "mean robot damping, N·m·s/rad",
    "patient_stiffness_nm_per_rad": "patient stiffness (estimated, or the simulator's), N·m/rad",
    "patient_damping_nms_per_rad": "patient damping, N·m·s/rad",
}
SAFETY_UNITS = {
    "t_s": "loop time of the event, s",
    "kind": "event kind (controller/runtime/alarms.py)",
    "joint": "joint concerned, or null",
    "value": "measured value, SI units of the kind (rad, rad/s, N·m, N·m/rad)",
    "limit": "the limit it met, same unit as value",
    "message": "the loop's own words",
}


def _field(name: str, unit: str) -> dict[str, Any]:
    return {**(_INTEGER if name in (*INTEGER_FIELDS, "t_ns", "samples") else _NUMBER),
            "description": unit}  # fmt: skip


def group_schema(group: SignalGroup, joints: Sequence[str]) -> dict[str, Any]:
    """The JSON schema of a telemetry group's messages, every field described with its unit."""
    units = JOINT_UNITS if group is CLINICAL else MODEL_UNITS
    props: dict[str, Any] = {"t_s": {"type": "number", "description": SCALAR_UNITS["t_s"]}}
    for name in group.scalar_fields:
        props[name] = _field(name, SCALAR_UNITS[name])
    for joint in joints:
        props[joint] = {
            "type": "object",
            "description": f"the {joint}",
            "properties": {name: _field(name, units[name]) for name in group.joint_fields},
            "required": list(group.joint_fields),
        }
    return {
        "title": f"exotutor.{group.name}",
        "description": group.description,
        "type": "object",
        "properties": props,
        "required": list(props),
    }


def _table_schema(title: str, fields: Sequence[str], strings: Sequence[str]) -> dict[str, Any]:
    units = STEP_METRIC_UNITS if title == "exotutor.step_metric" else SAFETY_UNITS
    return {
        "title": title,
        "type": "object",
        "properties": {
            f: (
                {"type": ["string", "null"], "description": units[f]}
                if f in strings
                else _field(f, units[f])
            )
            for f in fields
        },
        "required": list(fields),
    }


def _value(v: Any) -> Any:
    """A JSON value: NaN and infinities (not JSON) as null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


@dataclass(frozen=True, slots=True)
class McapSummary:
    """What :func:`write_mcap` wrote: messages per topic."""

    messages: dict[str, int]

    @property
    def frames(self) -> int:
        return self.messages.get(GROUPS[0].topic, 0)


def write_mcap(db: Session, session_id: int, out: IO[bytes]) -> McapSummary:
    """Write session ``session_id`` as MCAP to the binary stream ``out``.

    Raises:
        NotFoundError: no such session.
    """
    from mcap.writer import Writer

    session = get_session(db, session_id)
    joints = present_joints(session.exoskeleton_configuration)
    columns: Sequence[str] = session.telemetry_columns or PACKED_COLUMNS
    index = {name: i for i, name in enumerate(columns)}
    writer = Writer(out)
    writer.start(profile=PROFILE, library=f"exotutor {software_version()}")
    writer.add_metadata(
        "session",
        {
            "id": str(session.id),
            "patient": session.patient.code,
            "state": session.state,
            "plant": session.plant,
            "exoskeleton_configuration": session.exoskeleton_configuration,
            "controller_kind": session.controller_kind,
            "controller_params": json.dumps(session.controller_params),
            "software_version": session.software_version,
            "joints": ",".join(joints),
            "time": "loop clock since the session's first tick: log_time = t_ns, integer ns "
            "(tick count × loop period); t_s the stored float32 seconds",
            "schema_version": str(SCHEMA_VERSION),
            "convention": "channel clinical: degrees, clinical signs (hip/knee flexion +, ankle "
            "dorsiflexion +), phase in %; other channels: the model convention, rad",
        },
    )
    counts: dict[str, int] = {}
    channels: list[tuple[int, SignalGroup, _Layout]] = []
    for group in (CLINICAL, *GROUPS):
        schema_id = writer.register_schema(
            name=f"exotutor.{group.name}",
            encoding="jsonschema",
            data=json.dumps(group_schema(group, joints)).encode(),
        )
        channel_id = writer.register_channel(
            topic=group.topic, message_encoding="json", schema_id=schema_id
        )
        channels.append((channel_id, group, _layout(group, joints, index)))
        counts[group.topic] = 0
    t_col = index["t_s"]
    clock = LoopClock()
    for rows in iter_chunks(db, session_id):
        wide = _widen(rows, columns, joints, clock)
        for row in wide:
            t_s = row[t_col]
            stamp = row[len(columns)]  # t_ns, the first clinical column
            for channel_id, group, (scalars, per_joint) in channels:
                msg: dict[str, Any] = {"t_s": t_s}
                for name, i in zip(group.scalar_fields, scalars, strict=True):
                    msg[name] = row[i]
                for joint, fields in per_joint:
                    msg[joint] = {name: row[i] for name, i in fields}
                writer.add_message(
                    channel_id,
                    log_time=stamp,
                    publish_time=stamp,
                    data=json.dumps(msg, allow_nan=False).encode(),
                    sequence=counts[group.topic],
                )
                counts[group.topic] += 1
    counts[STEP_METRICS_TOPIC] = _write_table(
        writer,
        db,
        STEP_METRICS_TOPIC,
        "exotutor.step_metric",
        STEP_METRIC_FIELDS,
        ("joint",),
        select(StepMetric)
        .where(StepMetric.session_id == session_id)
        .order_by(StepMetric.t_start_s, StepMetric.step, StepMetric.subphase, StepMetric.joint),
        "t_start_s",
    )
    counts[SAFETY_TOPIC] = _write_table(
        writer,
        db,
        SAFETY_TOPIC,
        "exotutor.safety_event",
        SAFETY_FIELDS,
        ("kind", "joint", "message"),
        select(SafetyEvent)
        .where(SafetyEvent.session_id == session_id)
        .order_by(SafetyEvent.t_s, SafetyEvent.id),
        "t_s",
    )
    writer.finish()
    return McapSummary(counts)


_Layout = tuple[list[int], list[tuple[str, list[tuple[str, int]]]]]


def _layout(group: SignalGroup, joints: Sequence[str], index: dict[str, int]) -> _Layout:
    """Where each field of ``group`` sits in a row widened by :func:`_widen`."""
    wide = dict(index)
    for name in ("t_ns", "phase_pct"):
        wide[name] = len(index) + ("t_ns", "phase_pct").index(name)
    offset = len(index) + 2
    for j, joint in enumerate(joints):
        for n, name in enumerate(JOINT_UNITS):
            wide[f"clinical.{name}[{joint}]"] = offset + j * len(JOINT_UNITS) + n
    prefix = "clinical." if group is CLINICAL else ""
    scalars = [wide[name] for name in group.scalar_fields]
    per_joint = [
        (joint, [(name, wide[f"{prefix}{name}[{joint}]"]) for name in group.joint_fields])
        for joint in joints
    ]
    return scalars, per_joint


def _widen(
    rows: np.ndarray, columns: Sequence[str], joints: Sequence[str], clock: LoopClock
) -> list[list[Any]]:
    """Each stored row, then ``t_ns``, ``phase_pct`` and the clinical fields joint by joint,
    as JSON-ready values: counters and ``t_ns`` integers, NaN as None."""
    block = clinical_block(rows, columns, joints, clock)
    floats = np.column_stack(
        [rows.astype(np.float64), block["phase_pct"]]
        + [block[f"{joint}_{name}"] for joint in joints for name in JOINT_UNITS]
    )
    cells = floats.astype(object)
    cells[~np.isfinite(floats)] = None  # NaN is not JSON
    for name in INTEGER_FIELDS:
        if name in columns:
            i = list(columns).index(name)
            cells[:, i] = [None if v is None else int(v) for v in cells[:, i]]
    values = cells.tolist()
    stamps = block["t_ns"].tolist()
    width = len(columns)
    return [[*row[:width], stamps[n], *row[width:]] for n, row in enumerate(values)]


def _write_table(
    writer: Any,
    db: Session,
    topic: str,
    title: str,
    fields: Sequence[str],
    strings: Sequence[str],
    stmt: Any,
    time_field: str,
) -> int:
    schema_id = writer.register_schema(
        name=title,
        encoding="jsonschema",
        data=json.dumps(_table_schema(title, fields, strings)).encode(),
    )
    channel_id = writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)
    n = 0
    for record in db.scalars(stmt.execution_options(yield_per=500)):
        msg = {f: _value(getattr(record, f)) for f in fields}
        stamp = _ns(float(getattr(record, time_field)))
        writer.add_message(
            channel_id,
            log_time=stamp,
            publish_time=stamp,
            data=json.dumps(msg, allow_nan=False).encode(),
            sequence=n,
        )
        n += 1
    return n


def export_mcap(db: Session, session_id: int, path: str | Path) -> McapSummary:
    """:func:`write_mcap` into the file ``path`` (created or replaced).

    Raises:
        NotFoundError: no such session (no file is created).
    """
    get_session(db, session_id)
    with Path(path).open("wb") as out:
        return write_mcap(db, session_id, out)
