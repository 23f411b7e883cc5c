"""The plant: what the real-time loop drives, a simulated leg or a CANopen drive.

One interface for both, after python-can's ``BusABC``: public methods wrap private hooks,
:meth:`Plant.stop` is idempotent, a plant is a context manager and warns when it is dropped
without being stopped. Per control tick the loop calls::

    m = plant.start()          # bring up at zero torque; the first measurement
    while running:
        tau = controller(m)    # ... estimate, phase, controller, safety
        plant.write(tau)       # the torque to hold over the next period
        m = plant.read()       # the next period has passed: the new measurement
    plant.stop()               # zero torque, disabled (idempotent)

``step(command)`` is ``write`` then ``read``. ``read`` has the semantics of a CANopen SYNC:
the world advances one period holding the last written command, then is sampled. A
:class:`SimPlant` and a CAN drive emulator therefore produce the same sequence.

Errors (one base, subclasses that also inherit the matching builtin, as ``can.exceptions``):

* :class:`PlantError` — base of everything a plant raises on purpose;
* :class:`PlantTimeoutError` (also ``TimeoutError``) — a measurement, boot-up or SDO answer
  did not arrive in time;
* :class:`PlantFaultError` — the drive reports a fault (statusword, EMCY) or refused a setting;
* :class:`PlantConnectionError` (also ``ConnectionError``) — the bus failed (bus off, adapter
  gone) or the drive's heartbeat stopped;
* :class:`PlantStateError` (also ``RuntimeError``) — a call in the wrong state (``read``
  before ``start``, after ``stop``);
* :class:`PlantCommandError` (also ``ValueError``) — a command that is not three finite
  torques.

Plants are chosen by name with :func:`make_plant` (``sim``, ``can``, ``can-emulator``),
imported lazily so the simulator never loads python-can.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import ExotutorError
from controller.registry import Registry
from controller.system.setup import SimulationSetup
from controller.types import JointState

LOG = logging.getLogger(__name__)


class PlantError(ExotutorError):
    """Base of every error a plant raises on purpose."""


class PlantTimeoutError(PlantError, TimeoutError):
    """A measurement, a boot-up message or an SDO answer did not arrive in time."""


class PlantFaultError(PlantError):
    """The drive reports a fault (statusword, EMCY) or refused a configuration value."""


class PlantConnectionError(PlantError, ConnectionError):
    """The bus failed (bus off, adapter gone, closed) or the drive's heartbeat stopped."""


class PlantStateError(PlantError, RuntimeError):
    """A call in the wrong state: ``read`` before ``start`` or after ``stop``."""


class PlantCommandError(PlantError, ValueError):
    """A torque command that is not three finite numbers: refused, never sent."""


@dataclass(frozen=True, slots=True)
class PlantMeasurement:
    """What the plant measured at one tick, model convention.

    Attributes:
        state: measured angles (rad) and velocities (rad/s); ``t_s`` is the plant's own time
            stamp of the sample, s.
        tau_nm: shape (3,), the torque the actuators delivered over the period that ended at
            this sample, N m (the drive's torque actual; zeros at passive and absent joints).
    """

    state: JointState
    tau_nm: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PlantHealth:
    """What a plant with drives says of them now (for the device's health on the server).

    Attributes:
        drive_state: the drives' power state (CiA 402's name, e.g. ``OPERATION ENABLED``;
            ``JOINT: STATE`` per drive where they differ).
        heartbeat_age_ms: age of the oldest of the drives' last heartbeats (None: one never
            came).
        bus_load_pct: the share of the bus the loop's traffic takes (per tick SYNC, commands
            and measurements at the measured tick rate, plus the heartbeats), %.
    """

    drive_state: str | None
    heartbeat_age_ms: float | None
    bus_load_pct: float | None


def as_command(command_nm: ArrayLike) -> NDArray[np.float64]:
    """A torque command as three finite floats.

    Raises:
        PlantCommandError: any other shape, or a non-finite value.
    """
    command = np.asarray(command_nm, dtype=float)
    if command.shape != (3,) or not np.all(np.isfinite(command)):
        raise PlantCommandError(
            f"torque command {command_nm!r}: three finite torques (N m, hip, knee, ankle) "
            "are required; nothing was sent"
        )
    return command


class Plant(ABC):
    """A leg the loop can drive: started, read and written once per tick, stopped.

    Subclasses implement ``_start``, ``_read``, ``_write`` and ``_stop``; the public methods
    check the call order and the command. Commands are masked to the exoskeleton's active
    joints here, so no implementation can drive a passive joint.
    """

    kind: ClassVar[str] = "plant"

    def __init__(self, setup: SimulationSetup | None = None) -> None:
        self.setup = setup if setup is not None else SimulationSetup()
        self._active = self.setup.exoskeleton.active_mask
        self._started = False
        self._stopped = False

    @property
    def dt_s(self) -> float:
        """The control period the plant is sampled at, s."""
        return self.setup.dt_s

    @property
    def active_mask(self) -> NDArray[np.bool_]:
        return self._active.copy()

    @property
    def running(self) -> bool:
        return self._started and not self._stopped

    def health(self) -> PlantHealth | None:
        """The drives' state now, from the loop's thread (None: a plant without drives)."""
        return None

    def start(self) -> PlantMeasurement:
        """Bring the plant up at zero torque and return its first measurement.

        Raises:
            PlantStateError: already started (a stopped plant is not restarted: make a new one).
            PlantError: the bring-up failed (the plant is stopped again before this returns).
        """
        if self._started:
            raise PlantStateError(f"{self.kind} plant: start() was already called")
        self._started = True
        try:
            return self._start()
        except BaseException:
            self.stop()
            raise

    def read(self) -> PlantMeasurement:
        """Let one period pass holding the last command and return the new measurement.

        Raises:
            PlantStateError: not started, or stopped.
            PlantTimeoutError, PlantFaultError, PlantConnectionError: from the hardware.
        """
        self._require_running("read")
        return self._read()

    def write(self, command_nm: ArrayLike) -> None:
        """The torque (N m, model convention, (3,)) to hold from the next period on.

        Raises:
            PlantCommandError: not three finite torques.
            PlantStateError: not started, or stopped.
            PlantConnectionError: the bus refused the frame (the torque was not sent).
        """
        command = as_command(command_nm)
        self._require_running("write")
        self._write(np.where(self._active, command, 0.0))

    def step(self, command_nm: ArrayLike) -> PlantMeasurement:
        """``write(command)`` then ``read()``: hold a torque for one period."""
        self.write(command_nm)
        return self.read()

    def recover(self) -> None:
        """Clear a drive fault and re-enable at zero torque (after a safety reset).

        Raises:
            PlantError: the fault could not be cleared.
        """
        self._require_running("recover")
        self._recover()

    def stop(self) -> None:
        """Zero torque and disable; idempotent, never raises (failures are logged)."""
        if self._stopped:
            return
        self._stopped = True
        if not self._started:
            return
        try:
            self._stop()
        except Exception:  # stop is best effort: the drive's own watchdog is the backstop
            LOG.exception("%s plant: stop failed", self.kind)

    def _require_running(self, what: str) -> None:
        if not self._started:
            raise PlantStateError(f"{self.kind} plant: {what}() before start()")
        if self._stopped:
            raise PlantStateError(f"{self.kind} plant: {what}() after stop()")

    @abstractmethod
    def _start(self) -> PlantMeasurement: ...

    @abstractmethod
    def _read(self) -> PlantMeasurement: ...

    @abstractmethod
    def _write(self, command_nm: NDArray[np.float64]) -> None: ...

    @abstractmethod
    def _stop(self) -> None: ...

    def _recover(self) -> None:  # noqa: B027  (optional hook: most plants have no faults)
        """Nothing to clear by default."""

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __del__(self) -> None:
        if getattr(self, "_started", False) and not getattr(self, "_stopped", True):
            LOG.warning("%s plant was not stopped", type(self).__name__)


PLANT_KINDS = Registry(
    "plant",
    {
        "sim": "controller.runtime.sim_plant:SimPlant",
        "can": "controller.hardware.can_plant:CanPlant",
        "can-emulator": "controller.hardware.emulator_process:EmulatedCanPlant",
    },
    param_prefix="plant",
    positional=("setup",),
    noun="option",
)
"""Name -> ``module:Class``, imported on first use (the simulator never imports python-can)."""


def plant_class(kind: str) -> type[Plant]:
    """The class registered as ``kind``.

    Raises:
        ConfigError: an unknown name.
    """
    return PLANT_KINDS.resolve(kind)


def make_plant(kind: str, setup: SimulationSetup | None = None, **options: Any) -> Plant:
    """Build a plant by name: ``sim``, ``can`` or ``can-emulator``.

    ``options`` go to the class; for ``can`` and ``can-emulator`` they include every field
    of :class:`controller.hardware.settings.CanSettings` (``interface``, ``channel``,
    ``bitrate``, ``node_ids`` ...).

    Raises:
        ConfigError: an unknown kind or option, or a bad option value.
    """
    plant: Plant = PLANT_KINDS.build(kind, setup, **options)
    return plant


__all__ = [
    "PLANT_KINDS",
    "Plant",
    "PlantCommandError",
    "PlantConnectionError",
    "PlantError",
    "PlantFaultError",
    "PlantMeasurement",
    "PlantStateError",
    "PlantTimeoutError",
    "make_plant",
]
