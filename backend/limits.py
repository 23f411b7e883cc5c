"""Installation limits: what the clinic's technician set for this exoskeleton, which a
session, a scenario table or a live change may lower but never raise.

The limits come from the server's settings (``EXOTUTOR_TORQUE_LIMIT_NM``,
``EXOTUTOR_VELOCITY_LIMIT_RAD_S``, ``EXOTUTOR_STIFFNESS_MAX_NM_PER_RAD``, the ROM margins),
go into every loop's safety supervisor, and the torque limit goes to the drives at bring-up
(0x6072 on an EPOS4). A value asked for above them is refused (422) with the key and the
installation's value; a default above them is lowered silently.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from backend.settings import Settings
from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import range_of_motion_deg
from controller.runtime.safety import STALE_MS, SafetyLimits

DEFAULT_TORQUE_LIMIT_NM = 60.0


@dataclass(frozen=True, slots=True)
class InstallationLimits:
    torque_limit_nm: Mapping[str, float]
    velocity_limit_rad_s: float
    stiffness_max_nm_per_rad: float
    rom_warn_margin_deg: float
    rom_stop_margin_deg: float
    torque_growth_nm_per_s: float | None = None
    stiffness_growth_nm_per_rad_s: float | None = None
    stale_ms: float = STALE_MS
    """The longest a session may go without a sensor reading, ms (a scenario may lower it)."""

    @classmethod
    def from_settings(cls, settings: Settings) -> InstallationLimits:
        torque = {
            j: float(settings.torque_limit_nm.get(j, DEFAULT_TORQUE_LIMIT_NM)) for j in JOINTS
        }
        return cls(
            torque,
            settings.velocity_limit_rad_s,
            settings.stiffness_max_nm_per_rad,
            settings.rom_warn_margin_deg,
            settings.rom_stop_margin_deg,
            settings.torque_envelope_growth_nm_per_s,
            settings.stiffness_growth_nm_per_rad_s,
            settings.stale_ms,
        )

    def torque_cap_nm(self, active: Mapping[str, bool] | None = None) -> float:
        """The largest torque every actuated joint allows (the drives get one value)."""
        joints = [j for j in JOINTS if active is None or active.get(j, False)] or list(JOINTS)
        return min(self.torque_limit_nm[j] for j in joints)

    def safety_limits(
        self,
        session_torque_limit_nm: float,
        rom_deg: Mapping[str, tuple[float, float]] | None = None,
        stale_ms: float | None = None,
    ) -> SafetyLimits:
        """The supervisor's limits of one session: the installation's, lowered by the session
        (its torque limit, the patient's own range of motion where one is set, and its
        staleness limit ``stale_ms`` where the scenario sets one)."""
        return SafetyLimits(
            torque_limit_nm=session_torque_limit_nm,
            rom_deg=dict(rom_deg) if rom_deg else None,
            joint_torque_limit_nm=dict(self.torque_limit_nm),
            stiffness_limit_nm_per_rad=self.stiffness_max_nm_per_rad,
            velocity_limit_rad_s=self.velocity_limit_rad_s,
            rom_warn_margin_deg=self.rom_warn_margin_deg,
            rom_stop_margin_deg=self.rom_stop_margin_deg,
            torque_growth_nm_per_s=self.torque_growth_nm_per_s,
            stiffness_growth_nm_per_rad_s=self.stiffness_growth_nm_per_rad_s,
            stale_ms=min(self.stale_ms, stale_ms) if stale_ms is not None else self.stale_ms,
        )

    def rom_bounds_deg(self) -> dict[str, tuple[float, float]]:
        """The widest range of motion a patient's may be, per joint (clinical degrees): the
        walking task's range widened by the stop margin, where the mechanical stops sit."""
        margin = self.rom_stop_margin_deg
        task = range_of_motion_deg("walking")
        return {joint: (lo - margin, hi + margin) for joint, (lo, hi) in task.items()}

    def check_scenario(self, tables: Mapping[str, Any], active: Mapping[str, bool]) -> None:
        """Refuse scenario tables asking for more than the installation allows.

        Raises:
            ConfigError: naming the key and the installation's value.
        """
        exo = tables.get("exoskeleton")
        if isinstance(exo, Mapping) and "torque_limit_nm" in exo:
            cap = self.torque_cap_nm(active)
            _at_most("exoskeleton.torque_limit_nm", exo["torque_limit_nm"], cap, "N m")
        controller = tables.get("controller")
        if isinstance(controller, Mapping):
            self.check_controller(controller, active)
        safety = tables.get("safety")
        if isinstance(safety, Mapping) and "stale_ms" in safety:
            _at_most("safety.stale_ms", safety["stale_ms"], self.stale_ms, "ms")
        rom = safety.get("rom_deg") if isinstance(safety, Mapping) else None
        if isinstance(rom, Mapping):
            mechanical = self.rom_bounds_deg()
            for joint, bounds in rom.items():
                if joint not in mechanical or not isinstance(bounds, list | tuple):
                    continue  # the scenario's own check names the joint or the shape
                if len(bounds) != 2:
                    continue
                low, high = (float(b) for b in bounds)
                lo_mech, hi_mech = mechanical[joint]
                if low < lo_mech or high > hi_mech:
                    raise ConfigError(
                        f"safety.rom_deg.{joint} = [{low:g}, {high:g}]: a patient's range of "
                        f"motion must lie within the exoskeleton's mechanical range: allowed "
                        f"within [{lo_mech:g}, {hi_mech:g}] deg"
                    )

    def check_controller(self, params: Mapping[str, Any], active: Mapping[str, bool]) -> None:
        """Refuse controller parameters above the installation: stiffnesses (``*_nm_per_rad``)
        above its maximum stiffness, torques (``*_nm``) above its torque limit.

        Raises:
            ConfigError: naming the key and the installation's value.
        """
        for key, value in params.items():
            if key.endswith("_nm_per_rad"):
                _at_most(f"controller.{key}", value, self.stiffness_max_nm_per_rad, "N m/rad")
            elif key.endswith("_nm"):
                _at_most(
                    f"controller.{key}", value, self.torque_cap_nm(active), "N m", magnitude=True
                )


def _at_most(key: str, value: Any, cap: float, unit: str, *, magnitude: bool = False) -> None:
    values = value if isinstance(value, list | tuple) else [value]
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float):
            continue  # the controller's own validation names a non-number
        x = abs(float(v)) if magnitude else float(v)
        if math.isfinite(x) and x > cap:
            raise ConfigError(
                f"{key} = {value}: above this installation's limit of {cap:g} {unit}; a "
                "session may lower the installation's limits, never raise them"
            )
