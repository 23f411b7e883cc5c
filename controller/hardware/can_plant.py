"""The CAN plant: the active joints' CiA 402 drives plus the passive joints' encoders.

Per tick (:meth:`CanPlant.read`): supervise every drive's heartbeat, produce the host's
heartbeat when due (from the loop thread itself, never a background timer, so a stalled loop
stops it and the drives' own watchdog 0x1016/0x6007 takes over), send one SYNC, wait for every drive's TxPDOs, read the encoders.
:meth:`CanPlant.write` sends each drive its RxPDO (controlword + torque), which the drives
apply at the next SYNC. Joints without a drive or an encoder (absent) read NaN.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can
import canopen
import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.hardware.busload import heartbeat_load, tick_traffic
from controller.hardware.cia301 import NMT_STATE_OPERATIONAL, SYNC_COB_ID
from controller.hardware.drive import CanDrive, DriveInfo
from controller.hardware.encoders import JointEncoder
from controller.hardware.network import CanNetwork
from controller.hardware.profiles import drive_profile
from controller.hardware.settings import CanSettings
from controller.model.conventions import JOINTS
from controller.runtime.plant import (
    Plant,
    PlantError,
    PlantHealth,
    PlantMeasurement,
    PlantTimeoutError,
)
from controller.system.setup import SimulationSetup
from controller.types import JointState

LOG = logging.getLogger(__name__)

FIRST_SAMPLE_TIMEOUT_S = 0.1
"""The first SYNC after bring-up is not on the clock yet: it may take this long."""


def load_object_dictionary(settings: CanSettings, node_id: int) -> canopen.ObjectDictionary:
    """The drive's object dictionary: the user's EDS/DCF, else the project's minimal one.

    Raises:
        ConfigError: the file is missing or not an EDS/DCF.
    """
    path = settings.eds_path or str(drive_profile(settings.profile).eds_path())
    try:
        return canopen.import_od(path, node_id)
    except (OSError, ValueError, KeyError) as err:
        raise ConfigError(f"can.eds_path = {path!r}: not a readable EDS/DCF ({err})") from err


class CanPlant(Plant):
    """The exoskeleton on a CAN bus: one drive per active joint, an encoder per passive joint.

    Args:
        setup: which joints are active or passive, the control rate and the torque limit
            (the patient and simulator fields are not used).
        settings: bus, node ids, liveness; ``setting_fields`` override single fields
            (``interface="virtual", channel="x"``).
        bus: a bus opened by the caller (kept open on stop); else one is opened from the
            settings and closed on stop.
        encoders: one :class:`JointEncoder` per passive joint.
        reset_on_start: NMT-reset each drive and wait for its boot-up before configuring.
        clock: monotonic clock for the heartbeat supervision, s.

    Raises:
        ConfigError: an active joint without a node id, a passive one without an encoder,
            or a bad setting.
    """

    kind = "can"

    def __init__(
        self,
        setup: SimulationSetup | None = None,
        *,
        settings: CanSettings | None = None,
        bus: can.BusABC | None = None,
        encoders: Mapping[str, JointEncoder] | None = None,
        reset_on_start: bool = True,
        clock: Callable[[], float] = time.monotonic,
        **setting_fields: Any,
    ) -> None:
        super().__init__(setup)
        base = settings if settings is not None else CanSettings()
        self.settings = base.replace(**setting_fields) if setting_fields else base
        self.profile = drive_profile(self.settings.profile)
        exo = self.setup.exoskeleton
        self._joints_active = [j for j, a in zip(JOINTS, exo.active_mask, strict=True) if a]
        missing = [j for j in self._joints_active if j not in self.settings.node_ids]
        if missing:
            raise ConfigError(
                f"can.node_ids.{missing[0]}: the active {missing[0]} joint needs a drive node id"
            )
        self._encoders = dict(encoders or {})
        passive = [j for j, p in zip(JOINTS, exo.passive_mask, strict=True) if p]
        for joint in passive:
            if joint not in self._encoders:
                raise ConfigError(
                    f"plant.encoders.{joint}: the passive {joint} joint needs an encoder "
                    "(a JointEncoder), or make it absent in the exoskeleton configuration"
                )
        self._encoder_items = [(JOINTS.index(j), self._encoders[j]) for j in passive]
        self._bus = bus
        self._reset_on_start = reset_on_start
        self._clock = clock
        self._received = threading.Condition()
        self.net: CanNetwork | None = None
        self.drives: list[CanDrive] = []
        self._drive_index: list[int] = []
        self._heartbeat_period_s = self.settings.host_heartbeat_ms / 1000.0
        self._heartbeat_t = 0.0
        self._heartbeat_payload = bytes([NMT_STATE_OPERATIONAL])
        self._t0 = 0.0
        self._timeout_s = self.settings.tpdo_timeout_for(self.setup.dt_s)
        self._reads = 0
        self._load_mark = (0, 0.0)
        """Reads and clock at the last :meth:`health` (the tick rate is measured between)."""

    @property
    def drive_info(self) -> list[DriveInfo]:
        """What each drive reported at bring-up."""
        return [d.info for d in self.drives if d.info is not None]

    def _start(self) -> PlantMeasurement:
        s = self.settings
        self.net = CanNetwork.from_settings(s, self._bus).connect()
        for _, encoder in self._encoder_items:
            attach = getattr(encoder, "attach", None)  # an encoder on the bus (BusEncoder)
            if attach is not None:
                attach(self.net.network)
        for joint in self._joints_active:
            node_id = s.node_ids[joint]
            drive = CanDrive(
                self.net,
                joint,
                node_id,
                s,
                self.profile,
                load_object_dictionary(s, node_id),
                self.setup.torque_limit_nm,
                self._received,
                self._clock,
            )
            self.drives.append(drive)
            self._drive_index.append(JOINTS.index(joint))
        for drive in self.drives:
            drive.bring_up(reset=self._reset_on_start)
        self._t0 = self._clock()
        self._load_mark = (0, self._t0)
        self._send_heartbeat(self._t0)
        return self._sample(max(self._timeout_s, FIRST_SAMPLE_TIMEOUT_S))

    def _send_heartbeat(self, now: float) -> None:
        assert self.net is not None
        self.net.send(*self._heartbeat_frame(now))

    def _heartbeat_frame(self, now: float) -> tuple[int, bytes]:
        self._heartbeat_t = now
        return 0x700 + self.settings.host_node_id, self._heartbeat_payload

    def _read(self) -> PlantMeasurement:
        # The SYNC goes out even when a drive's heartbeat is lost: the zero torque the loop
        # wrote after the trip takes effect only at a SYNC (synchronous RxPDO).
        now = self._clock()
        self._reads += 1
        before: list[tuple[int, bytes]] = []  # sent in one batch with the SYNC
        if now - self._heartbeat_t >= self._heartbeat_period_s:
            before.append(self._heartbeat_frame(now))
        lost: PlantError | None = None
        for drive in self.drives:
            try:
                drive.check_alive(now)
            except PlantError as err:
                lost = lost or err
        try:
            measurement = self._sample(before=before)
        except PlantError:
            if lost is not None:
                raise lost from None
            raise
        if lost is not None:
            raise lost
        return measurement

    def _sample(
        self, timeout_s: float | None = None, before: list[tuple[int, bytes]] | None = None
    ) -> PlantMeasurement:
        assert self.net is not None
        timeout_s = self._timeout_s if timeout_s is None else timeout_s
        drives = self.drives
        with self._received:
            for drive in drives:
                drive.got = 0
        t_s = self._clock() - self._t0
        if before:
            self.net.send_many([*before, (SYNC_COB_ID, b"")])
        else:
            self.net.send(SYNC_COB_ID, b"")
        with self._received:
            arrived = self._received.wait_for(self._all_received, timeout_s)
        if not arrived:
            late = [f"{d.joint} (node {d.node_id})" for d in drives if d.got != 3]
            raise PlantTimeoutError(
                f"no TxPDOs from {', '.join(late)} within {timeout_s * 1e3:.1f} ms of SYNC"
            )
        q = np.full(3, np.nan)
        qd = np.full(3, np.nan)
        tau = np.zeros(3)
        for index, drive in zip(self._drive_index, drives, strict=True):
            sample = drive.sample()
            q[index], qd[index], tau[index] = sample.q_rad, sample.qd_rad_s, sample.tau_nm
        for index, encoder in self._encoder_items:
            q[index], qd[index] = encoder.read()
        return PlantMeasurement(JointState(t_s, q, qd), tau)

    def health(self) -> PlantHealth | None:
        """The drives' power state and heartbeat age, and the bus load of the loop's traffic
        at the tick rate measured since the last call (from the loop's thread)."""
        drives = self.drives
        if not drives:
            return None
        now = self._clock()
        states = {d.joint: d.power_state().value for d in drives}
        distinct = set(states.values())
        drive_state = (
            distinct.pop()
            if len(distinct) == 1
            else ", ".join(f"{joint}: {state}" for joint, state in states.items())
        )
        ages = [d.heartbeat_age_s(now) for d in drives]
        age_ms = None if any(a is None for a in ages) else 1e3 * max(a or 0.0 for a in ages)
        reads, since = self._load_mark
        elapsed = now - since
        load_pct = None
        if elapsed > 0.0 and self._reads > reads:
            s = self.settings
            rate_hz = (self._reads - reads) / elapsed
            fraction = tick_traffic(len(drives), self.profile).load(s.bitrate, rate_hz)
            fraction += heartbeat_load(
                s.bitrate, len(drives), s.host_heartbeat_ms, s.drive_heartbeat_ms
            )
            load_pct = 100.0 * fraction
            self._load_mark = (self._reads, now)
        return PlantHealth(drive_state, age_ms, load_pct)

    def _all_received(self) -> bool:
        return all(d.got == 3 for d in self.drives)

    def _write(self, command_nm: NDArray[np.float64]) -> None:
        assert self.net is not None
        commands = command_nm.tolist()
        self.net.send_many(
            [
                drive.torque_frame(commands[index])
                for index, drive in zip(self._drive_index, self.drives, strict=True)
            ]
        )

    def _recover(self) -> None:
        for drive in self.drives:
            drive.fault_reset()

    def _stop(self) -> None:
        problems: list[str] = []
        for drive in self.drives:
            try:
                if self.net is not None:
                    drive.send_torque(0.0)
            except PlantError as err:
                problems.append(f"{drive.joint}: zero torque RxPDO: {err}")
            problems += [f"{drive.joint}: {p}" for p in drive.shutdown()]
            drive.detach()
        for _, encoder in self._encoder_items:
            detach = getattr(encoder, "detach", None)
            if detach is not None and self.net is not None:
                detach(self.net.network)
        if self.net is not None:
            self.net.close()
        if problems:
            LOG.warning("CAN plant stop: %s", "; ".join(problems))
