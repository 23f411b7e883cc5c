"""Scenario files: one TOML file describes a whole simulated session.

Example (every key is optional; see ``controller/data/default_scenario.toml``)::

    seed = 7
    steps = 40
    schedule = "gait"           # a live session's clock: stance and swing; "swing": the seed's
    preset = "moderate"          # fallback for every joint block that is missing
    [subject]
    mass_kg = 85.0
    height_m = 1.77
    [exoskeleton]
    configuration = "knee"      # or per joint: hip = "passive", knee = "active", ...
    actuator = "ideal"          # or "rsea"
    [gait]
    speed_kmh = 1.9
    dataset = "falisse2019"
    [patient]
    participation = "active"
    schedule = [{from_step = 0, preset = "severe"}, {from_step = 18, preset = "mild"}]
    [patient.knee]
    stiffness_nm_per_rad = [120, 80]   # sub-phase 1, sub-phase 2; each may be [low, high]
    damping_nms_per_rad = [5, 5]
    [controller]
    kind = "fixed"
    stiffness_nm_per_rad = 30
    damping_nms_per_rad = 2
    [sensors]
    angle_noise_std_deg = 0.02

The file is parsed into pydantic models that check its *shape* (known keys, types); the
values are then checked by the domain objects themselves (``Subject``, ``Patient`` ...), so
every range lives in one place. Any error becomes a :class:`ScenarioError` that names the
field and the allowed values.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from controller.control.base import (
    CONTROLLER_KINDS,
    Controller,
    check_controller_acts,
    make_controller,
)
from controller.errors import ConfigError
from controller.model.anthropometry import ExoskeletonLinks, Subject
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import (
    CONFIGURATIONS,
    DEFAULT_CONFIGURATION,
    Exoskeleton,
    JointMode,
    PassiveJoint,
)
from controller.model.gait import DEFAULT_DATASET, GaitReference
from controller.system.actuator import SeaParameters
from controller.system.patient import (
    DEFAULT_PRESET,
    JointImpedance,
    Participation,
    Patient,
    Range,
    ScheduledChange,
)
from controller.system.setup import Sensors, SimulationSetup

DEFAULT_STEPS = 40


class ScenarioError(ConfigError):
    """A scenario file or flag is malformed or out of range."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SubjectSection(_Section):
    mass_kg: float = 85.0
    height_m: float = 1.77


class ExoskeletonSection(_Section):
    configuration: str = DEFAULT_CONFIGURATION
    hip: JointMode | None = None
    knee: JointMode | None = None
    ankle: JointMode | None = None
    actuator: str = "ideal"
    torque_limit_nm: float = 60.0
    passive_stiffness_nm_per_rad: float = 0.0
    passive_damping_nms_per_rad: float = 0.1
    thigh_kg: float = 2.0
    shank_kg: float = 1.5
    foot_kg: float = 0.5
    sea_spring_nm_per_rad: float = 104.0
    sea_bandwidth_hz: float = 20.0


class GaitSection(_Section):
    speed_kmh: float = 1.9
    dataset: str = DEFAULT_DATASET
    harmonics: int = 8
    stride_time_s: float | None = None


PhaseValue = float | list[float]


class JointSection(_Section):
    stiffness_nm_per_rad: PhaseValue | list[PhaseValue] | None = None
    damping_nms_per_rad: PhaseValue | list[PhaseValue] | None = None


class ScheduleEntrySection(_Section):
    from_step: int
    preset: str
    participation: str | None = None


class PatientSection(_Section):
    participation: str = "active"
    passive_damping_nms_per_rad: float = 0.5
    hip: JointSection | None = None
    knee: JointSection | None = None
    ankle: JointSection | None = None
    schedule: list[ScheduleEntrySection] | None = None


class ControllerSection(BaseModel):
    """``kind`` plus the kind's own parameters (checked by the controller's constructor)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    kind: str = "fixed"


class SensorsSection(_Section):
    angle_noise_std_deg: float = 0.02
    velocity_cutoff_hz: float = 25.0


class SimulationSection(_Section):
    control_rate_hz: float = 200.0
    substeps: int = 4
    integrator: str = "rk4"


class SafetySection(_Section):
    """A patient's own range of motion (clinical degrees per joint, ``[low, high]``): a
    therapist narrows the task's range after surgery or for a fragile joint; the supervisor
    warns past it and stops at it plus the mechanical margin. Never wider than the task's.

    ``stale_ms``: how long the session may go without a sensor reading before it stops, ms
    (a duration, the same at every loop rate; None: the installation's, which it may only
    lower). ``stale_ticks``, the older count of tolerated ticks, is converted with the
    scenario's loop rate: ``(stale_ticks + 0.5) / rate`` (the same stop at that rate)."""

    rom_deg: dict[str, tuple[float, float]] | None = None
    stale_ms: float | None = None
    stale_ticks: int | None = None


class ScenarioFile(_Section):
    seed: int = 0
    steps: int = DEFAULT_STEPS
    schedule: str = "gait"
    """``gait``: a session walks stance and swing on the stride time; ``swing``: swing phases
    back to back, the seed's simulations (:data:`controller.system.setup.SCHEDULES`)."""
    preset: str = DEFAULT_PRESET
    subject: SubjectSection = SubjectSection()
    exoskeleton: ExoskeletonSection = ExoskeletonSection()
    gait: GaitSection = GaitSection()
    patient: PatientSection = PatientSection()
    controller: ControllerSection = ControllerSection()
    sensors: SensorsSection = SensorsSection()
    simulation: SimulationSection = SimulationSection()
    safety: SafetySection = SafetySection()


@dataclass(frozen=True, slots=True)
class Scenario:
    """A validated scenario: the simulation set-up and the controller to run on it."""

    setup: SimulationSetup
    steps: int
    preset: str
    controller_kind: str
    controller_params: Mapping[str, Any] = field(default_factory=dict)
    rom_deg: Mapping[str, tuple[float, float]] | None = None
    """The patient's own range of motion (``[safety] rom_deg``), None: the task's."""
    stale_ms: float | None = None
    """The staleness limit (``[safety] stale_ms``, or ``stale_ticks`` converted), ms; None:
    the installation's."""

    def make_controller(self) -> Controller:
        return make_controller(self.controller_kind, self.controller_params)


def _allowed_keys(loc: tuple[Any, ...]) -> list[str]:
    """The keys the section at ``loc`` (without its last element) accepts."""
    model: type[BaseModel] = ScenarioFile
    for part in loc[:-1]:
        if isinstance(part, int):  # an entry of a list of tables (``patient.schedule``)
            continue
        annotation = model.model_fields[str(part)].annotation
        candidates = [annotation]
        while candidates:  # unwrap Optional[...] and list[...] down to the table's model
            c = candidates.pop(0)
            if isinstance(c, type) and issubclass(c, BaseModel):
                model = c
                break
            candidates += list(getattr(c, "__args__", ()))
    return list(model.model_fields)


def _format_validation_error(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        where = ".".join(str(p) for p in e["loc"])
        if e["type"] == "extra_forbidden":
            lines.append(
                f"{where}: unknown key; allowed here: {', '.join(_allowed_keys(e['loc']))}"
            )
        else:
            lines.append(f"{where}: {e['msg']} (got {e.get('input')!r})")
    return "invalid scenario:\n  " + "\n  ".join(lines)


def _phase_ranges(value: Any, where: str) -> tuple[Range, Range]:
    """``v`` | ``[v1, v2]`` | ``[[lo, hi], v2]`` ... -> one (low, high) range per sub-phase."""
    if isinstance(value, int | float):
        return ((float(value),) * 2, (float(value),) * 2)
    if not isinstance(value, list) or len(value) != 2:
        raise ScenarioError(
            f"{where} = {value!r}: give one number, or two values (sub-phase 1, sub-phase 2), "
            "each a number or a [low, high] range"
        )
    ranges = []
    for v in value:
        if isinstance(v, int | float):
            ranges.append((float(v), float(v)))
        elif isinstance(v, list) and len(v) == 2:
            ranges.append((float(v[0]), float(v[1])))
        else:
            raise ScenarioError(f"{where} = {value!r}: each sub-phase is a number or [low, high]")
    return ranges[0], ranges[1]


def _patient(doc: ScenarioFile, actuated_preset: str) -> Patient:
    base = Patient.from_preset(actuated_preset).joints
    overrides: dict[str, JointImpedance] = {}
    for joint in JOINTS:
        section: JointSection | None = getattr(doc.patient, joint)
        if section is None:
            continue
        default = base[joint]
        stiffness = (
            default.stiffness_nm_per_rad
            if section.stiffness_nm_per_rad is None
            else _phase_ranges(
                section.stiffness_nm_per_rad, f"patient.{joint}.stiffness_nm_per_rad"
            )
        )
        damping = (
            default.damping_nms_per_rad
            if section.damping_nms_per_rad is None
            else _phase_ranges(section.damping_nms_per_rad, f"patient.{joint}.damping_nms_per_rad")
        )
        overrides[joint] = JointImpedance(stiffness, damping)
    participation = doc.patient.participation
    if participation not in ("active", "passive"):
        raise ScenarioError(
            f"patient.participation = {participation!r}: allowed values are active, passive"
        )
    return Patient.from_preset(
        actuated_preset,
        participation,
        overrides,
        doc.patient.passive_damping_nms_per_rad,
        _schedule(doc.patient.schedule or [], participation),
    )


def _schedule(entries: list[ScheduleEntrySection], participation: str) -> list[ScheduledChange]:
    """``[patient] schedule``: each entry's participation defaults to the patient's."""
    out: list[ScheduledChange] = []
    for i, entry in enumerate(entries):
        value = entry.participation or participation
        if value not in tuple(Participation):
            raise ScenarioError(
                f"patient.schedule[{i}].participation = {value!r}: allowed values are "
                f"{', '.join(tuple(Participation))}"
            )
        try:
            out.append(ScheduledChange(entry.from_step, entry.preset, Participation(value)))
        except ConfigError as err:
            message = str(err).replace("patient.schedule.", f"patient.schedule[{i}].", 1)
            if message.startswith("preset = "):
                message = f"patient.schedule[{i}].{message}"
            raise ScenarioError(message) from None
    return out


def _exoskeleton(section: ExoskeletonSection) -> Exoskeleton:
    if section.configuration not in CONFIGURATIONS:
        raise ScenarioError(
            f"exoskeleton.configuration = {section.configuration!r}: allowed values are "
            f"{', '.join(CONFIGURATIONS)}"
        )
    modes = list(CONFIGURATIONS[section.configuration])
    for i, joint in enumerate(JOINTS):
        mode = getattr(section, joint)
        if mode is not None:
            modes[i] = mode
    return Exoskeleton(
        modes=tuple(modes),  # type: ignore[arg-type]
        passive=PassiveJoint(
            section.passive_stiffness_nm_per_rad, section.passive_damping_nms_per_rad
        ),
        links=ExoskeletonLinks(section.thigh_kg, section.shank_kg, section.foot_kg),
    )


def exoskeleton_of(raw: Mapping[str, Any]) -> Exoskeleton:
    """The exoskeleton of a parsed scenario's ``[exoskeleton]`` table alone (a stored
    session's, to check a change of controller against it).

    Raises:
        ScenarioError: a malformed table or an unknown configuration.
    """
    try:
        section = ExoskeletonSection.model_validate(dict(raw.get("exoskeleton") or {}))
    except ValidationError as err:
        raise ScenarioError(_format_validation_error(err)) from None
    try:
        return _exoskeleton(section)
    except ScenarioError:
        raise
    except (ConfigError, ValueError) as err:
        raise ScenarioError(str(err)) from None


def _merge(base: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(dict(out[key]), value)
        else:
            out[key] = value
    return out


def apply_overrides(raw: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Command-line flags over a parsed file.

    ``exoskeleton.configuration`` from a flag replaces the file's per-joint modes, and a
    ``controller.kind`` other than the file's drops the file's parameters of the old kind.
    """
    raw = dict(raw)
    exo_override = overrides.get("exoskeleton", {})
    if "configuration" in exo_override and isinstance(raw.get("exoskeleton"), Mapping):
        raw["exoskeleton"] = {k: v for k, v in raw["exoskeleton"].items() if k not in JOINTS}
    ctrl_override = overrides.get("controller", {})
    file_ctrl = raw.get("controller")
    if (
        "kind" in ctrl_override
        and isinstance(file_ctrl, Mapping)
        and file_ctrl.get("kind", "fixed") != ctrl_override["kind"]
    ):
        raw["controller"] = {}
    return _merge(raw, overrides)


def build_scenario(raw: Mapping[str, Any]) -> Scenario:
    """Validate a parsed scenario (a TOML document as a dict, flags already applied).

    Raises:
        ScenarioError: anything malformed or out of range; the message names the field.
    """
    try:
        doc = ScenarioFile.model_validate(dict(raw))
    except ValidationError as err:
        raise ScenarioError(_format_validation_error(err)) from None
    try:
        exo_section = doc.exoskeleton
        exoskeleton = _exoskeleton(exo_section)
        setup = SimulationSetup(
            subject=Subject(doc.subject.mass_kg, doc.subject.height_m),
            exoskeleton=exoskeleton,
            gait=GaitReference.from_dataset(
                doc.gait.dataset, doc.gait.speed_kmh, doc.gait.harmonics, doc.gait.stride_time_s
            ),
            patient=_patient(doc, doc.preset),
            sensors=Sensors(doc.sensors.angle_noise_std_deg, doc.sensors.velocity_cutoff_hz),
            actuator=exo_section.actuator,
            sea=SeaParameters(
                spring_nm_per_rad=exo_section.sea_spring_nm_per_rad,
                bandwidth_hz=exo_section.sea_bandwidth_hz,
            ),
            torque_limit_nm=exo_section.torque_limit_nm,
            control_rate_hz=doc.simulation.control_rate_hz,
            substeps=doc.simulation.substeps,
            integrator=doc.simulation.integrator,
            seed=doc.seed,
            schedule=doc.schedule,
        )
        if not (1 <= doc.steps <= 100_000):
            raise ScenarioError(f"steps = {doc.steps}: allowed range is 1-100000")
        kind = doc.controller.kind
        if kind not in CONTROLLER_KINDS:
            raise ScenarioError(
                f"controller.kind = {kind!r}: allowed values are {', '.join(CONTROLLER_KINDS)}"
            )
        params = dict(doc.controller.model_extra or {})
        rom = doc.safety.rom_deg
        for joint, (low, high) in (rom or {}).items():
            if joint not in JOINTS:
                raise ScenarioError(
                    f"safety.rom_deg.{joint}: unknown joint; allowed: {', '.join(JOINTS)}"
                )
            if not -180.0 <= low < high <= 180.0:
                raise ScenarioError(
                    f"safety.rom_deg.{joint} = [{low:g}, {high:g}]: give [low, high] degrees, "
                    "-180 <= low < high <= 180"
                )
        stale_ms = _stale_ms(doc.safety, setup.control_rate_hz)
        scenario = Scenario(setup, doc.steps, doc.preset, kind, params, rom, stale_ms)
        scenario.make_controller()  # refuse bad controller parameters now, not mid-run
        check_controller_acts(kind, exoskeleton)  # nor a controller that would give nothing
    except ScenarioError:
        raise
    except (ConfigError, ValueError) as err:
        raise ScenarioError(str(err)) from None
    return scenario


def _stale_ms(safety: SafetySection, rate_hz: float) -> float | None:
    """``safety.stale_ms``, or the older ``safety.stale_ticks`` converted at ``rate_hz``.

    Raises:
        ScenarioError: both given, or a value out of range.
    """
    if safety.stale_ms is not None and safety.stale_ticks is not None:
        raise ScenarioError(
            "safety.stale_ticks: give safety.stale_ms (a duration, ms) or the older "
            "stale_ticks, not both"
        )
    if safety.stale_ticks is not None:
        if not (0 <= safety.stale_ticks <= 1000):
            raise ScenarioError(
                f"safety.stale_ticks = {safety.stale_ticks}: allowed range is 0-1000"
            )
        return (safety.stale_ticks + 0.5) * 1000.0 / rate_hz
    if safety.stale_ms is not None and not (1.0 <= safety.stale_ms <= 1000.0):
        raise ScenarioError(f"safety.stale_ms = {safety.stale_ms:g}: allowed range is 1-1000 ms")
    return safety.stale_ms


def load_scenario(
    path: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> Scenario:
    """Read a scenario file (or the defaults when ``path`` is None) and apply ``overrides``.

    Raises:
        ScenarioError: a missing or unreadable file, bad TOML, or a bad value.
    """
    raw: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            raw = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ScenarioError(f"scenario file {p} does not exist") from None
        except tomllib.TOMLDecodeError as err:
            raise ScenarioError(f"scenario file {p} is not valid TOML: {err}") from None
    return build_scenario(apply_overrides(raw, overrides or {}))
