"""Request and response bodies of the REST API (the contract other tools are written against).

Numeric fields carry their allowed range twice: in the OpenAPI schema (``minimum``/
``maximum``, so clients and schemathesis know it) and in a validator whose message states
the whole range with its unit, so a 422 names the field, the value and what is allowed.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, GetCoreSchemaHandler, GetJsonSchemaHandler
from pydantic_core import core_schema

from controller.control.base import CONTROLLER_KINDS
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import CONFIGURATIONS
from controller.model.gait import SPEED_RANGE_KMH
from controller.system.patient import PRESETS
from sessions.passwords import MIN_PASSWORD_LENGTH

SIDES = ("left", "right", "both", "none")
THIS_YEAR = datetime.now(UTC).year
MAX_NOTES_CHARS = 2000
MAX_SESSION_NOTES_CHARS = 4000


@dataclass(frozen=True, slots=True)
class Range:
    """``Annotated`` metadata: the number must lie in ``[low, high]`` (``unit`` for the message).

    It adds ``minimum``/``maximum`` to the JSON schema and a validator whose message states
    the whole range, where pydantic's own ``ge``/``le`` would name one bound only.
    """

    low: float
    high: float
    unit: str = ""

    def check(self, value: float) -> float:
        if not (self.low <= value <= self.high):
            suffix = f" {self.unit}" if self.unit else ""
            raise ValueError(f"{value!r}: allowed range is {self.low:g}-{self.high:g}{suffix}")
        return value

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> Any:
        return core_schema.no_info_after_validator_function(self.check, handler(source))

    def __get_pydantic_json_schema__(self, schema: Any, handler: GetJsonSchemaHandler) -> Any:
        out = handler(schema)
        out.update(minimum=self.low, maximum=self.high)
        return out


@dataclass(frozen=True, slots=True)
class OneOf:
    """``Annotated`` metadata: the string must be one of ``values`` (listed in schema and message)."""

    values: tuple[str, ...]

    def check(self, value: str) -> str:
        if value not in self.values:
            raise ValueError(f"{value!r}: allowed values are {', '.join(self.values)}")
        return value

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> Any:
        return core_schema.no_info_after_validator_function(self.check, handler(source))

    def __get_pydantic_json_schema__(self, schema: Any, handler: GetJsonSchemaHandler) -> Any:
        out = handler(schema)
        out["enum"] = list(self.values)
        return out


ALPHA_RANGE = (0.0, 1e9)
BETA_RANGE = (0.0, 1e9)
CLINICAL_ALPHA_RANGE = (1e2, 1e5)
"""α a therapist may set: around both optimising controllers' defaults (1e3 and 1.5e4)."""
CLINICAL_BETA_RANGE = (0.1, 10.0)
"""β a therapist may set (both controllers default to 1)."""
DURATION_RANGE_S = (5.0, 3600.0)

Alpha = Annotated[float, Range(*ALPHA_RANGE)]
Beta = Annotated[float, Range(*BETA_RANGE)]


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Token(BaseModel):
    access_token: str
    token_type: Literal["bearer"] = "bearer"
    expires_in: int
    username: str
    role: str


class Me(BaseModel):
    username: str
    role: str
    sites: dict[str, str] = {}
    """The caller's sites, each with what the membership adds (member, therapist, admin)."""


class UserIn(_Body):
    username: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")]
    role: Annotated[str, OneOf(("therapist", "researcher", "admin"))]
    password: Annotated[str, Field(min_length=8, max_length=256)]
    sites: list[Annotated[str, Field(min_length=1, max_length=64)]] | None = None
    """The user's sites (membership ``member``); default the only site there is, or the
    creating site admin's only site."""


class UserOut(BaseModel):
    id: int
    username: str
    role: str
    created_at: datetime
    sites: dict[str, str] = {}
    """Site name → what the membership adds there (member, therapist, admin)."""


class SiteIn(_Body):
    name: Annotated[
        str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    ]


class SiteOut(BaseModel):
    id: int
    name: str
    created_at: datetime
    members: int
    patients: int


class DeviceOut(BaseModel):
    """A device (an exoskeleton, or a simulated one) of a site."""

    id: int
    name: str
    site: str
    plant: str
    interface: str | None = None
    channel: str | None = None
    node_ids: dict[str, int] = Field(default_factory=dict)
    limits: dict[str, Any] = Field(default_factory=dict)
    owner_host: str | None = None
    session: int | None = None
    """The live session on the device (starting, running or paused), if any."""


class DeviceHealthOut(BaseModel):
    """What the server knows of a device now: its live session's loop and the last stop.

    ``drive_state`` (CiA 402 power state), ``heartbeat_age_ms`` (the oldest drive's last
    heartbeat) and ``bus_load_pct`` (the loop's traffic at its measured tick rate) come from
    the loop process of the device's live CAN session, published five times a second; None
    for a simulated device or one with no live session."""

    device: str
    plant: str
    ok: bool
    session: int | None = None
    run_state: str | None = None
    safety_state: str | None = None
    drive_state: str | None = None
    heartbeat_age_ms: float | None = None
    bus_load_pct: float | None = None
    last_fault: dict[str, Any] | None = None
    message: str


class MembershipIn(_Body):
    """One site of a user, with what the membership adds there."""

    site: Annotated[str, Field(min_length=1, max_length=64)]
    role: Annotated[str, OneOf(("member", "therapist", "admin"))] = "member"


class PasswordIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    password: Annotated[str, Field(min_length=MIN_PASSWORD_LENGTH, max_length=256)]


class PasswordChangeIn(PasswordIn):
    current_password: Annotated[str, Field(min_length=1, max_length=256)]


class RoleIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    role: Annotated[str, Field(pattern=r"^(therapist|researcher|admin)$")]


class AccountOut(UserOut):
    disabled: bool


class TicketOut(BaseModel):
    ticket: str
    expires_in: int


class PatientIn(_Body):
    code: Annotated[
        str, Field(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    ]
    birth_year: Annotated[int, Range(1900, THIS_YEAR)] | None = None
    height_m: Annotated[float, Range(0.5, 2.5, "m")] | None = None
    mass_kg: Annotated[float, Range(10.0, 300.0, "kg")] | None = None
    affected_side: Annotated[str, OneOf(SIDES)] = "none"
    notes: Annotated[str, Field(max_length=MAX_NOTES_CHARS)] = ""
    site: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    """The patient's site; default the creator's only site."""


class PatientPatch(_Body):
    birth_year: Annotated[int, Range(1900, THIS_YEAR)] | None = None
    height_m: Annotated[float, Range(0.5, 2.5, "m")] | None = None
    mass_kg: Annotated[float, Range(10.0, 300.0, "kg")] | None = None
    affected_side: Annotated[str, OneOf(SIDES)] | None = None
    notes: Annotated[str, Field(max_length=MAX_NOTES_CHARS)] | None = None


class PatientOut(BaseModel):
    id: int
    code: str
    birth_year: int | None
    height_m: float | None
    mass_kg: float | None
    affected_side: str
    notes: str
    """Empty for a researcher who is not a therapist member of the patient's site."""
    created_at: datetime
    site: str = ""


class ControllerIn(BaseModel):
    """``kind`` plus the kind's own parameters (checked by the controller's constructor)."""

    model_config = ConfigDict(extra="allow")
    kind: Annotated[str, OneOf(tuple(CONTROLLER_KINDS))] = "mpc"


class LinkLossIn(_Body):
    policy: Annotated[str, OneOf(("hold", "ramp", "stop"))] = "ramp"
    timeout_s: Annotated[float, Range(0.5, 120.0, "s")] = 3.0
    ramp_s: Annotated[float, Range(0.0, 120.0, "s")] = 5.0


class SessionIn(_Body):
    patient_id: Annotated[int, Field(ge=1, le=2**31 - 1)]
    preset: Annotated[str, OneOf(tuple(PRESETS))] = "moderate"
    exoskeleton: Annotated[str, OneOf(tuple(CONFIGURATIONS))] = "knee"
    controller: ControllerIn = Field(default_factory=ControllerIn)
    alpha: Alpha | None = None
    beta: Beta | None = None
    speed_kmh: Annotated[float, Range(*SPEED_RANGE_KMH, "km/h")] = 1.9
    duration_s: Annotated[float, Range(*DURATION_RANGE_S, "s")] = 300.0
    stiffness_max_nm_per_rad: Annotated[float, Range(1.0, 500.0, "N·m/rad")] | None = Field(
        None,
        description="The support ceiling: the most stiffness the controller may give (mpc, "
        "optimal); the installation's limit still applies.",
    )
    participation: Annotated[str, OneOf(("active", "passive"))] = "active"
    seed: Annotated[int, Range(0, 2**31 - 1)] = 0
    link_loss: LinkLossIn | None = None
    rom_deg: dict[Annotated[str, OneOf(JOINTS)], tuple[float, float]] | None = Field(
        None,
        description="The patient's range of motion per joint, clinical degrees (low, high), "
        "within the exoskeleton's mechanical range (GET /api/presets: bounds.rom_deg); the "
        "supervisor's warning and stop bands follow it. Joints left out keep the task's range.",
    )
    device: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        None,
        description="The device (exoskeleton) to run on, by name; default: the only device "
        "of the patient's site.",
    )
    scenario: dict[str, Any] | None = Field(
        None,
        description="Researchers: scenario-file tables (as in scenarios/*.toml) under the "
        "fields above, e.g. {'sensors': {'angle_noise_std_deg': 0.05}}.",
    )


class LiveStatus(BaseModel):
    run_state: str
    safety_state: str
    tick: int
    step: int
    misses: int
    assistance_scale: float
    """The share of the controller's assistance the joints get now (0 while paused or stopped)."""
    link_loss: str | None = None
    stop: dict[str, Any] | None = None
    """The stop that holds the session at zero torque: kind, joint, value, limit, t_s, message,
    and ``again`` (true: it re-triggered after a safety reset of this session)."""
    controllers: list[dict[str, str]] = []
    """The screens controlling the session (username, device); the others observe."""
    dropped_frames: int = 0
    """Telemetry frames the recorder could not store so far (shown: never lost silently)."""
    figures: dict[str, Any] | None = None
    """The server's counters of the session so far (:mod:`sessions.live_figures`): steps,
    walking_time_s, cadence_steps_per_min, distance_m, assistance_pct, t_s."""


class SessionOut(BaseModel):
    id: int
    patient_id: int
    state: str
    plant: str
    device: str | None = None
    """The device's name (None: a session from before devices)."""
    preset: str | None
    exoskeleton: str
    controller: dict[str, Any]
    alpha: float | None
    beta: float | None
    speed_kmh: float | None
    duration_s: float | None
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    end_reason: str | None
    recorded_frames: int
    dropped_frames: int
    live: LiveStatus | None = None
    server: str | None = None
    """The server the session runs on: its device's (``owner_host``), else this one."""
    server_url: str | None = None
    read_only: bool = False
    """True: another server runs it (its device is wired there); this one shows it from the
    store, and its start, pause, resume, stop and live changes answer 409 naming that server."""
    figures: dict[str, Any] | None = None
    """The bedside figures as the recorder last stored them (steps, walking time, cadence,
    distance …; every server reads them, ``live.figures`` is the running server's own)."""


class WeightsIn(_Body):
    alpha: Alpha
    beta: Beta


class WeightsOut(BaseModel):
    alpha: float
    beta: float


class ControllerOut(BaseModel):
    kind: str
    params: dict[str, Any]


class EStopOut(BaseModel):
    latched: bool
    sessions: list[int] = Field(default_factory=list)
    ticks: dict[str, int | str] = Field(
        default_factory=dict,
        description=(
            "Per session: the tick from which torque is zero, or 'starting' for a loop still "
            "warming up (it comes up at zero torque)."
        ),
    )
    by: str | None = Field(default=None, description="Who last latched or reset the e-stop.")
    at: str | None = Field(default=None, description="When (UTC, ISO 8601).")
    durable: bool = Field(
        default=True,
        description="Whether the latch was on disk when the reply left (the write goes on "
        "if not: a busy disk may take seconds to fsync; the e-stop itself acted already; a "
        "latch_durable audit entry follows when it is done). GET /api/estop: whether the "
        "latch in force is on disk now.",
    )
    acknowledged: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description=(
            "Per session whose loop acknowledged the press: tick, the generation and the "
            "estop value it acted on, and at_ns (CLOCK_MONOTONIC ns of the acknowledgement)."
        ),
    )
    received_ns: int | None = Field(
        default=None,
        description="CLOCK_MONOTONIC ns when the press reached whoever set the words.",
    )
    set_ns: int | None = Field(
        default=None, description="CLOCK_MONOTONIC ns when every loop's e-stop word was set."
    )
    via: str | None = Field(
        default=None,
        description="Who set the words: 'listener' (the e-stop listener process) or 'server'.",
    )
    servers: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="Per other server of the database the press was sent on to (after this "
        "server's own loops stopped): reached (true/false), url, and its sessions, ticks and "
        "acknowledged, or the error that kept it from being reached, and heartbeat_age_s.",
    )
    not_reached: list[str] = Field(
        default_factory=list,
        description="The servers the press was sent on to that did not take it (named, never "
        "silently: their sessions may still be assisting).",
    )
    generations: dict[str, int] = Field(
        default_factory=dict,
        description="Per session, the generation of its e-stop word this press set (what its "
        "loop acknowledges; GET /api/estop's acknowledged follows it).",
    )
    direct_url: str | None = Field(
        default=None,
        description="Where to press the e-stop so that no other traffic of the web server can "
        "delay it: the e-stop listener's own HTTP door (POST, the login token as the body or a "
        "bearer header; the reply names each loop's tick). None: no door; press here.",
    )


class SafetyResetIn(BaseModel):
    """Why a therapist clears a session's own safety stop (kept in the audit trail)."""

    model_config = ConfigDict(extra="forbid")

    reason: Annotated[str, Field(min_length=3, max_length=500)]


class SafetyResetOut(BaseModel):
    session_id: int
    message: str


class ViewerOut(BaseModel):
    enabled: bool
    port: int | None = None
    url: str | None = None
    session_id: int | None = None


class NotesIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    notes: Annotated[str, Field(max_length=MAX_SESSION_NOTES_CHARS)]
