"""The safety supervisor: the last block before the plant, applied after every controller.

Each tick :meth:`SafetySupervisor.check` takes the measurement (or its absence), the
controller's torque and stiffness, and any plant error, and returns the torque that may be
sent. In order:

1. **stops** (latched until :meth:`SafetySupervisor.reset`): a drive fault or lost
   connection/heartbeat; no measurement for longer than ``stale_ms`` (a duration on the
   loop's clock, the same at 200 Hz and 1 kHz: a late tick is not a stale measurement, a
   measurement that did not come within ``stale_ms`` of the last one is);
   a non-finite angle or velocity at a present joint, or a non-finite command; a velocity
   above ``velocity_limit_rad_s``; a joint at its mechanical limit (range of motion plus
   ``rom_stop_margin_deg``); an e-stop (its own latched state, ``estop``). A stop gives zero
   torque in the same tick.
2. **range of motion**, in the manner of IEC 60601-1-8 (alarms that mean something):

   * the *mechanical limit* of an actuated joint is the task's range (seed 002 Table 1,
     :data:`controller.model.exoskeleton.RANGE_OF_MOTION_DEG`, or ``rom_deg``) widened by
     ``rom_stop_margin_deg``: a stop (high priority);
   * a *warning* (low priority, ``rom_warning``) when a joint leaves the range the patient's
     own reference gait covers (``reference_deg``, see :func:`controller.runtime.rom.reference_range_deg`) widened by
     ``rom_reference_margin_deg``, so normal gait never warns, even where the reference
     itself crosses Table 1 (the Falisse knee peaks at 66 deg, Table 1 says 60). It has
     hysteresis: it clears (``rom_warning_cleared``) only once the joint has been back inside
     by ``rom_clear_deg`` for ``rom_clear_s``. Without a reference (or for a joint whose
     range ``rom_deg`` sets) the task's range is the warning range, as before;
   * past the task's edge plus ``rom_warn_margin_deg`` (never inside the warning range) the
     torque that pushes further out fades linearly to zero at the mechanical limit
     (``rom_fade``, medium priority; torque that pushes back in is kept);
   * a *passive* joint (present, not actuated) is the patient's own movement, which the robot
     neither causes nor can stop: it never fades or stops the session on its own (a foot-drop
     ankle in plantarflexion is the pathology, not a robot hazard). It warns only within
     ``passive_notice_deg`` of its mechanical limit (or beyond its reference range, whichever
     is further out). Only a non-finite reading stops for a passive joint: a dead encoder
     poisons every model-based prediction.
3. **limits** on the command: stiffness (a controller reporting K above the limit has that
   joint's torque scaled by K_limit / K), torque per joint (clipped), and the rate at which
   the torque magnitude may grow (``torque_rate_limit_nm_per_s``; falling towards zero is
   never slowed, so a fade or a stop acts at once).

Every trip and every limit that becomes active is a :class:`SafetyEvent` (timestamped, with
the joint, the value and the limit), emitted once per episode, with a priority (stops
``high``; limits that change the command ``medium``; ROM warnings and the rate limit ``low``;
resets and clearings ``info``). The state is ``ok``, ``warning`` (a medium-priority limit
acted this tick), ``stopped`` or ``estop``; low-priority conditions are
:attr:`SafetySupervisor.notices`. The kinds, states and priorities, and their words, are
:mod:`controller.runtime.alarms`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError
from controller.model.conventions import JOINTS, SIGN, model_rad_to_clinical_deg
from controller.model.exoskeleton import Exoskeleton, range_of_motion_deg
from controller.model.gait import GaitReference
from controller.runtime.alarms import EVENT_PRIORITY, STOP_KINDS
from controller.runtime.rom import Band, RomBands, WarningLatch, reference_range_deg
from controller.types import JointState


def rom_warning_text(
    joint: str, value: float, edge: float, actuated: bool, mechanical: float | None = None
) -> str:
    """What a ROM warning says to a person (the supervisor's events, and a display that
    rebuilds them from kind, joint, value and limit)."""
    if actuated:
        return (
            f"{joint} at {value:.1f} deg, beyond the patient's usual range (edge {edge:.1f} deg): "
            "assistance continues; watch the movement"
        )
    limit = "" if mechanical is None else f" ({mechanical:g} deg)"
    return (
        f"passive {joint} at {value:.1f} deg, near its mechanical limit{limit}: the robot does "
        "not drive it and assistance continues; check the foot and the brace"
    )


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    """One trip or limit episode.

    Attributes:
        t_s: loop time of the tick, s.
        tick: loop tick index.
        kind: one of :data:`~controller.runtime.alarms.EVENT_KINDS`.
        joint: ``hip``, ``knee``, ``ankle`` or ``""`` when not joint-specific.
        value: the offending value (unit of the limit; EMCY code or tick count where noted).
        limit: the limit it was checked against (NaN where there is none).
        message: a sentence for a person.

    Its :attr:`priority` follows from the kind
    (:data:`~controller.runtime.alarms.EVENT_PRIORITY`).
    """

    t_s: float
    tick: int
    kind: str
    joint: str
    value: float
    limit: float
    message: str = ""

    @property
    def stops(self) -> bool:
        """True for a trip that zeroes the torque until a reset."""
        return self.kind in STOP_KINDS

    @property
    def priority(self) -> str:
        """``high``, ``medium``, ``low`` or ``info`` (the kind's, in the vocabulary)."""
        return EVENT_PRIORITY.get(self.kind, "info")


STALE_MS = 50.0
"""The default of :attr:`SafetyLimits.stale_ms`: one drive heartbeat period (50 ms), a third of
the drive's own watchdog on the host (0x1016, 150 ms) and well above the host's worst
scheduling stalls measured on a 2-core PC (about 18 ms); docs/safety-and-intended-use.md."""


def stale_limit_s(limits: SafetyLimits, dt_s: float) -> float:
    """The staleness limit in force, s: ``stale_ms``, or the older ``stale_ticks`` converted
    with the control period ``dt_s``."""
    if limits.stale_ticks is not None:
        return (limits.stale_ticks + 0.5) * dt_s
    return limits.stale_ms / 1000.0


def _positive(name: str, value: float, low: float, high: float) -> None:
    if not (math.isfinite(value) and low <= value <= high):
        raise ConfigError(f"safety.{name} = {value}: allowed range is {low:g}-{high:g}")


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """The supervisor's limits (SI units; angles of the ROM in clinical degrees).

    Attributes:
        torque_limit_nm: largest torque per joint, N m.
        joint_torque_limit_nm: lower limits for some joints (an installation's per-joint
            limits), N m; each joint gets the smaller of this and ``torque_limit_nm``.
        stiffness_limit_nm_per_rad: largest robot stiffness a controller may use, N m/rad.
        torque_rate_limit_nm_per_s: fastest growth of the torque magnitude, N m/s.
        velocity_limit_rad_s: joint speed that stops the session, rad/s.
        task: range-of-motion task of seed 002 Table 1 (walking, stair-ascent, stair-descent,
            sit-to-stand).
        rom_deg: per-joint (low, high) clinical degrees replacing the task's.
        rom_warn_margin_deg: past the ROM edge by this much, assistance starts to fade, deg
            (never inside the warning range).
        rom_stop_margin_deg: past the edge by this much is the mechanical limit: stop, deg.
        rom_reference_margin_deg: how far beyond the patient's reference range a joint may go
            before a ROM warning, deg.
        rom_clear_deg, rom_clear_s: a ROM warning clears once the joint has been back inside
            its warning range by ``rom_clear_deg`` for ``rom_clear_s`` (hysteresis).
        passive_notice_deg: a passive joint warns within this of its mechanical limit, deg.
        torque_growth_nm_per_s, stiffness_growth_nm_per_rad_s: after a live change, how
            fast the torque envelope and the stiffness may grow (None: not limited; see
            :mod:`controller.runtime.growth`).
        stale_ms: how long the loop may go without a measurement, ms (the command is held
            meanwhile); a reading that does not come within it stops. A duration, not a
            count of ticks, so a session is equally safe and equally tolerant at any rate
            (docs/safety-and-intended-use.md says how the default was chosen).
        stale_ticks: the older form of the same limit, in ticks tolerated (one more
            stops); None: ``stale_ms`` is the limit. Where it is given the supervisor
            converts it with its period (``(stale_ticks + 0.5) * dt``), so at the rate it
            was written for it stops at the same tick as before.
    """

    torque_limit_nm: float = 60.0
    joint_torque_limit_nm: Mapping[str, float] | None = None
    stiffness_limit_nm_per_rad: float = 300.0
    torque_rate_limit_nm_per_s: float = 2000.0
    velocity_limit_rad_s: float = 10.0
    task: str = "walking"
    rom_deg: Mapping[str, tuple[float, float]] | None = None
    rom_warn_margin_deg: float = 10.0
    rom_stop_margin_deg: float = 20.0
    stale_ticks: int | None = None
    torque_growth_nm_per_s: float | None = None
    stiffness_growth_nm_per_rad_s: float | None = None
    rom_reference_margin_deg: float = 5.0
    rom_clear_deg: float = 2.0
    rom_clear_s: float = 0.5
    passive_notice_deg: float = 5.0
    stale_ms: float = STALE_MS
    _rom: dict[str, tuple[float, float]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _positive("torque_limit_nm", self.torque_limit_nm, 0.1, 500.0)
        for joint, value in dict(self.joint_torque_limit_nm or {}).items():
            if joint not in JOINTS:
                raise ConfigError(
                    f"safety.joint_torque_limit_nm.{joint}: unknown joint; allowed: {', '.join(JOINTS)}"
                )
            _positive(f"joint_torque_limit_nm.{joint}", float(value), 0.1, 500.0)
        _positive("stiffness_limit_nm_per_rad", self.stiffness_limit_nm_per_rad, 0.0, 2000.0)
        _positive("torque_rate_limit_nm_per_s", self.torque_rate_limit_nm_per_s, 1.0, 1e6)
        _positive("velocity_limit_rad_s", self.velocity_limit_rad_s, 0.1, 100.0)
        _positive("rom_warn_margin_deg", self.rom_warn_margin_deg, 0.0, 90.0)
        _positive("rom_stop_margin_deg", self.rom_stop_margin_deg, 0.1, 90.0)
        if self.rom_stop_margin_deg <= self.rom_warn_margin_deg:
            raise ConfigError(
                f"safety.rom_stop_margin_deg = {self.rom_stop_margin_deg}: must exceed "
                f"safety.rom_warn_margin_deg = {self.rom_warn_margin_deg}"
            )
        _positive("rom_reference_margin_deg", self.rom_reference_margin_deg, 0.0, 90.0)
        _positive("rom_clear_deg", self.rom_clear_deg, 0.0, 90.0)
        _positive("rom_clear_s", self.rom_clear_s, 0.0, 60.0)
        _positive("passive_notice_deg", self.passive_notice_deg, 0.0, 90.0)
        if self.stale_ticks is not None and not (0 <= self.stale_ticks <= 1000):
            raise ConfigError(f"safety.stale_ticks = {self.stale_ticks}: allowed range is 0-1000")
        _positive("stale_ms", self.stale_ms, 1.0, 1000.0)
        rom = dict(range_of_motion_deg(self.task))
        for joint, bounds in dict(self.rom_deg or {}).items():
            if joint not in JOINTS:
                raise ConfigError(
                    f"safety.rom_deg.{joint}: unknown joint; allowed: {', '.join(JOINTS)}"
                )
            low, high = (float(b) for b in bounds)
            if not (-180.0 <= low < high <= 180.0):
                raise ConfigError(
                    f"safety.rom_deg.{joint} = {bounds}: give (low, high) degrees, "
                    "-180 <= low < high <= 180"
                )
            rom[joint] = (low, high)
        object.__setattr__(self, "_rom", rom)

    @property
    def rom(self) -> dict[str, tuple[float, float]]:
        """The range of motion in force, clinical degrees per joint."""
        return dict(self._rom)


@dataclass(frozen=True, slots=True)
class SafetyOutput:
    """What :meth:`SafetySupervisor.check` decided for one tick."""

    command_nm: NDArray[np.float64]
    state: str
    events: tuple[SafetyEvent, ...]


_SIGN: list[float] = SIGN.tolist()


def _sign(x: float) -> float:
    """``np.sign`` of one float (0 at zero)."""
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


@dataclass(frozen=True, slots=True)
class _BandLists:
    """:class:`RomBands` as lists of floats, for the per-tick checks."""

    warn_low: list[float]
    warn_high: list[float]
    fade_low: list[float]
    fade_high: list[float]
    stop_low: list[float]
    stop_high: list[float]


class SafetySupervisor:
    """Limits, trips and the e-stop latch of one session, one tick at a time.

    Args:
        limits: the limits.
        exoskeleton: which joints are present (checked) and active (commanded).
        dt_s: the control period, s (for the rate limit and the warnings' hysteresis).
        reference_deg: the range the patient's reference gait covers, (low, high) clinical
            degrees per joint (:func:`reference_range_deg`); None: warn at the task's range.
    """

    def __init__(
        self,
        limits: SafetyLimits,
        exoskeleton: Exoskeleton,
        dt_s: float,
        reference_deg: Mapping[str, Band] | None = None,
    ) -> None:
        self.limits = limits
        self._active = exoskeleton.active_mask
        self._present = exoskeleton.present_mask
        self._dt_s = dt_s
        self._rate_step_nm = limits.torque_rate_limit_nm_per_s * dt_s
        per_joint = dict(limits.joint_torque_limit_nm or {})
        self._torque_limit = np.array(
            [min(limits.torque_limit_nm, float(per_joint.get(j, math.inf))) for j in JOINTS]
        )
        self.bands = RomBands.build(
            limits.rom,
            self._active.tolist(),
            fade_margin_deg=limits.rom_warn_margin_deg,
            stop_margin_deg=limits.rom_stop_margin_deg,
            reference=reference_deg,
            reference_margin_deg=limits.rom_reference_margin_deg,
            passive_notice_deg=limits.passive_notice_deg,
            explicit=tuple(dict(limits.rom_deg or {})),
        )
        self._warnings = WarningLatch(limits.rom_clear_deg, limits.rom_clear_s, dt_s)
        self._previous = [0.0, 0.0, 0.0]
        self._stale_s = stale_limit_s(limits, dt_s)
        self._seen_s: float | None = None  # loop clock of the last measurement
        self._stopped: set[str] = set()
        self._estop = False
        self._episodes: set[tuple[str, int]] = set()
        self._state = "ok"
        self._events: list[SafetyEvent] = []
        self._outward = [1.0, 1.0, 1.0]
        self._tick, self._t_s = 0, 0.0
        # The tick runs on Python floats, not NumPy: on 3 joints each array operation costs
        # more than its arithmetic (the check took 160 µs a tick at 1 kHz, now a fraction).
        self._active_idx: list[int] = np.flatnonzero(self._active).tolist()
        self._present_idx: list[int] = np.flatnonzero(self._present).tolist()
        self._torque_max: list[float] = self._torque_limit.tolist()
        b = self.bands
        self._edges = _BandLists(
            b.warn_low.tolist(),
            b.warn_high.tolist(),
            b.fade_low.tolist(),
            b.fade_high.tolist(),
            b.stop_low.tolist(),
            b.stop_high.tolist(),
        )

    @classmethod
    def for_gait(
        cls, limits: SafetyLimits, exoskeleton: Exoskeleton, dt_s: float, gait: GaitReference
    ) -> SafetySupervisor:
        """A supervisor that warns beyond the range of the patient's reference ``gait``."""
        return cls(limits, exoskeleton, dt_s, reference_range_deg(gait))

    @property
    def state(self) -> str:
        return self._state

    @property
    def stopped(self) -> bool:
        """A trip or e-stop is latched (zero torque until :meth:`reset`)."""
        return self._estop or bool(self._stopped)

    @property
    def estop_latched(self) -> bool:
        return self._estop

    @property
    def notices(self) -> tuple[tuple[str, str], ...]:
        """The low-priority conditions standing now, ``(kind, joint)`` (ROM warnings, with
        their hysteresis): what a display shows as a notice, apart from :attr:`state`."""
        return tuple(("rom_warning", JOINTS[j]) for j in np.flatnonzero(self._warnings.active))

    @property
    def priority(self) -> str | None:
        """The most urgent condition standing now: ``high`` (stopped or e-stop), ``medium``
        (a limit acted on the last tick), ``low`` (a notice) or None."""
        if self.stopped:
            return "high"
        if self._state == "warning":
            return "medium"
        return "low" if self._warnings.active.any() else None

    @property
    def stop_kinds(self) -> str:
        """The latched stops, comma-separated (empty when none)."""
        return ", ".join(sorted(self._stopped | ({"estop"} if self._estop else set())))

    # -- commands ------------------------------------------------------------------------------

    def estop(self, tick: int, t_s: float) -> SafetyEvent:
        """Latch the e-stop: zero torque from this tick until :meth:`reset`."""
        self._estop = True
        self._state = "estop"
        self._previous = [0.0, 0.0, 0.0]
        return SafetyEvent(
            t_s, tick, "estop", "", math.nan, math.nan, "e-stop: zero torque, latched"
        )

    def clear_estop(self, tick: int, t_s: float) -> SafetyEvent:
        """Release the e-stop only: the session's own trips stay latched (a per-session
        :meth:`reset` clears those, after someone has looked at that patient)."""
        self._estop = False
        self._previous = [0.0, 0.0, 0.0]
        self._state = "stopped" if self._stopped else "ok"
        still = f"; still stopped by {', '.join(sorted(self._stopped))}" if self._stopped else ""
        return SafetyEvent(
            t_s, tick, "reset", "", math.nan, math.nan, f"reset: cleared estop{still}"
        )

    def reset(self, tick: int, t_s: float, *, keep_estop: bool = False) -> SafetyEvent:
        """Clear this session's trips, and the e-stop unless ``keep_estop`` (a cause still
        present trips again next tick)."""
        cleared = sorted(self._stopped | ({"estop"} if self._estop and not keep_estop else set()))
        self._estop = self._estop and keep_estop
        self._stopped.clear()
        self._episodes.clear()
        self._warnings.reset()
        self._seen_s = None
        self._previous = [0.0, 0.0, 0.0]
        self._state = "estop" if self._estop else "ok"
        kept = "; the e-stop stays latched" if self._estop else ""
        return SafetyEvent(
            t_s,
            tick,
            "reset",
            "",
            math.nan,
            math.nan,
            f"reset: cleared {', '.join(cleared) or 'nothing'}{kept}",
        )

    # -- the tick --------------------------------------------------------------------------------

    def check(
        self,
        tick: int,
        t_s: float,
        state: JointState | None,
        command_nm: ArrayLike,
        stiffness_nm_per_rad: ArrayLike | None = None,
        fault: tuple[str, str] | None = None,
        now_s: float | None = None,
    ) -> SafetyOutput:
        """The torque that may be sent this tick.

        Args:
            tick, t_s: the loop's tick index and time (stamped on events).
            state: the measurement, or ``None`` when none arrived this tick.
            command_nm: the controller's torque (3,), model convention.
            stiffness_nm_per_rad: the controller's stiffness in force (3,), or None.
            fault: ``(kind, message)`` of a stop found outside the supervisor this tick
                (``drive_fault``, ``connection_lost`` from the plant, ``controller_error``).
            now_s: the loop's clock now, s (staleness is measured on it; None: ``t_s``).
        """
        self._events = []
        self._tick, self._t_s = tick, t_s
        warning = False
        if fault is not None:
            self._trip(fault[0], -1, math.nan, math.nan, fault[1])
        fade: list[float] | None = None
        now = t_s if now_s is None else now_s
        if state is None:
            if self._seen_s is None:  # none yet: the session's first period counts
                self._seen_s = now - self._dt_s
            gap_s = now - self._seen_s
            if gap_s > self._stale_s + 1e-6:  # 1 µs: a gap of exactly the limit is allowed
                self._trip(
                    "stale_measurement",
                    -1,
                    gap_s * 1e3,
                    self._stale_s * 1e3,
                    f"no sensor reading for {gap_s * 1e3:.0f} ms "
                    f"(limit {self._stale_s * 1e3:.0f} ms)",
                )
        else:
            self._seen_s = now
            fade, warning = self._check_state(state)
        given = np.asarray(command_nm, dtype=float).tolist()
        command = [0.0, 0.0, 0.0]
        for j in self._active_idx:
            command[j] = given[j]
        for j in range(3):
            if not math.isfinite(command[j]):
                self._trip(
                    "non_finite",
                    j,
                    command[j],
                    math.nan,
                    f"controller torque at the {JOINTS[j]} is {command[j]}",
                )
                break
        if self.stopped:
            self._previous = [0.0, 0.0, 0.0]
            self._state = "estop" if self._estop else "stopped"
            return SafetyOutput(np.zeros(3), self._state, tuple(self._events))
        warning |= self._limit(command, fade, stiffness_nm_per_rad)
        self._state = "warning" if warning else "ok"
        return SafetyOutput(np.array(command), self._state, tuple(self._events))

    def _check_state(self, state: JointState) -> tuple[list[float] | None, bool]:
        """Trips and ROM on the measurement; the fade factor of outward torque per joint
        (None: no joint fading)."""
        lim = self.limits
        q: list[float] = np.asarray(state.q_rad, dtype=float).tolist()
        qd: list[float] = np.asarray(state.qd_rad_s, dtype=float).tolist()
        for j in self._present_idx:
            if not (math.isfinite(q[j]) and math.isfinite(qd[j])):
                self._trip(
                    "non_finite",
                    j,
                    q[j],
                    math.nan,
                    f"measured angle/velocity at the {JOINTS[j]} is {q[j]}/{qd[j]}",
                )
                return None, False
        # A passive joint moves as the patient moves it: only an actuated one trips on speed.
        for j in self._active_idx:
            if abs(qd[j]) > lim.velocity_limit_rad_s:
                self._trip(
                    "velocity_limit",
                    j,
                    qd[j],
                    lim.velocity_limit_rad_s,
                    f"{JOINTS[j]} at {qd[j]:.2f} rad/s (limit {lim.velocity_limit_rad_s})",
                )
                break
        clinical: list[float] = model_rad_to_clinical_deg(q).tolist()
        b = self._edges
        self._warn_rom(clinical)
        above = [clinical[j] - b.fade_high[j] for j in range(3)]
        below = [b.fade_low[j] - clinical[j] for j in range(3)]
        fade: list[float] | None = None
        for j in self._active_idx:
            value = clinical[j]
            out_high = above[j] > below[j]
            if value >= b.stop_high[j] or value <= b.stop_low[j]:
                edge = float(self.limits.rom[JOINTS[j]][1 if out_high else 0])
                mechanical = b.stop_high[j] if out_high else b.stop_low[j]
                self._trip(
                    "rom_stop",
                    j,
                    value,
                    edge,
                    f"{JOINTS[j]} at {value:.1f} deg, at its mechanical limit {mechanical:g} deg "
                    f"({lim.rom_stop_margin_deg:g} deg past the {lim.task} range edge {edge:g})",
                )
            e = max(above[j], below[j])
            start = b.fade_high[j] if out_high else b.fade_low[j]
            fading = e > 0.0
            self._episode(
                "rom_fade",
                j,
                fading,
                value,
                start,
                "{joint} assistance fading out at {value:.1f} deg (fade from {limit:g} deg)",
            )
            if fading:
                span = b.stop_high[j] - start if out_high else start - b.stop_low[j]
                fade = fade or [1.0, 1.0, 1.0]
                fade[j] = max(0.0, 1.0 - e / span) if span > 0.0 else 0.0
        # Torque pushes outward when its clinical sign points away from the range.
        self._outward = [1.0 if above[j] > below[j] else -1.0 for j in range(3)]
        return fade, fade is not None

    def _warn_rom(self, clinical: list[float]) -> None:
        """Low-priority ROM warnings with hysteresis (:class:`WarningLatch`), every present
        joint against its warn band."""
        b = self._edges
        for j in self._present_idx:
            above = clinical[j] - b.warn_high[j]
            below = b.warn_low[j] - clinical[j]
            out_high = above > below
            change = self._warnings.update(j, max(above, below))
            if change is None:
                continue
            value = clinical[j]
            low, high = b.warn_low[j], b.warn_high[j]
            edge = high if out_high else low
            if change == "set":
                text = self._warning_text(j, value, edge, out_high)
                self._emit("rom_warning", j, value, edge, text)
            else:
                self._emit(
                    "rom_warning_cleared",
                    j,
                    value,
                    edge,
                    f"{JOINTS[j]} back inside {low:.1f} to {high:.1f} deg",
                )

    def _warning_text(self, j: int, value: float, edge: float, out_high: bool) -> str:
        mechanical = self._edges.stop_high[j] if out_high else self._edges.stop_low[j]
        return rom_warning_text(JOINTS[j], value, edge, bool(self._active[j]), mechanical)

    def _limit(
        self,
        command: list[float],
        fade: list[float] | None,
        stiffness: ArrayLike | None,
    ) -> bool:
        """Stiffness, ROM fade, torque and rate limits, in place; True if a medium-priority
        one (stiffness, fade, torque) acted."""
        lim = self.limits
        acted = False
        active = self._active_idx
        if stiffness is not None:
            k: list[float] = np.asarray(stiffness, dtype=float).tolist()
            k_max = lim.stiffness_limit_nm_per_rad
            for j in active:
                over = k[j] > k_max
                acted |= self._episode(
                    "stiffness_limit",
                    j,
                    over,
                    k[j],
                    k_max,
                    "{joint} stiffness {value:.1f} N m/rad over the limit {limit:g}",
                )
                if over:
                    command[j] *= k_max / k[j]
        if fade is not None:
            for j in range(3):
                if _SIGN[j] * command[j] * self._outward[j] > 0.0:
                    command[j] = command[j] * fade[j]
            acted = True
        torque_max = self._torque_max
        for j in active:
            over = abs(command[j]) > torque_max[j]
            acted |= self._episode(
                "torque_limit",
                j,
                over,
                command[j],
                torque_max[j],
                "{joint} torque {value:.1f} N m clipped to {limit:g}",
            )
        step = self._rate_step_nm
        prev = self._previous
        for j in range(3):
            c = min(max(command[j], -torque_max[j]), torque_max[j])
            room = abs(prev[j]) + step if _sign(c) == _sign(prev[j]) else step
            limited = min(abs(c), room)
            if j in active:  # low priority: it smooths, it does not withhold help
                self._episode(
                    "torque_rate_limit",
                    j,
                    limited < abs(c) - 1e-12,
                    abs(c - prev[j]) / self._dt_s,
                    lim.torque_rate_limit_nm_per_s,
                    "{joint} torque rising at {value:.0f} N m/s, limit {limit:g}",
                )
            command[j] = _sign(c) * limited
        self._previous = list(command)
        return acted

    # -- events ----------------------------------------------------------------------------------

    def _emit(self, kind: str, joint: int, value: float, limit: float, message: str) -> None:
        name = JOINTS[joint] if joint >= 0 else ""
        self._events.append(SafetyEvent(self._t_s, self._tick, kind, name, value, limit, message))

    def _trip(self, kind: str, joint: int, value: float, limit: float, message: str) -> None:
        key = (kind, joint)
        if key not in self._episodes:
            self._episodes.add(key)
            self._emit(kind, joint, value, limit, message)
        self._stopped.add(kind)

    def _episode(
        self, kind: str, joint: int, active: bool, value: float, limit: float, template: str
    ) -> bool:
        """Emit an event when a limit becomes active; forget it when it clears.

        ``template`` is formatted (``{joint}``, ``{value}``, ``{limit}``) only when an event
        is emitted: the check runs every tick, the events are rare.
        """
        key = (kind, joint)
        if active and key not in self._episodes:
            self._episodes.add(key)
            message = template.format(joint=JOINTS[joint], value=value, limit=limit)
            self._emit(kind, joint, value, limit, message)
        elif not active:
            self._episodes.discard(key)
        return active
