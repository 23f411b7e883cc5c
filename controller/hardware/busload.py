"""CAN bus load of the control loop: bits per frame with worst-case stuffing, per tick.

A CAN 2.0A data frame with ``n`` data bytes has ``47 + 8 n`` bits, of which ``34 + 8 n``
(SOF to CRC) are subject to bit stuffing: at worst one stuff bit per 4 bits after the
first, ``floor((34 + 8 n - 1) / 4)`` (docs/architecture.md, "CAN bus load"). Per control tick the bus
carries one SYNC and, for each drive, its RxPDO and two TxPDOs; heartbeats add a little per
second.
"""

from __future__ import annotations

from dataclasses import dataclass

from controller.hardware.drive import TX2_ENTRIES, rx_entries, tx1_entries
from controller.hardware.profiles import DriveProfile, drive_profile
from controller.hardware.settings import BITRATES


def frame_bits(data_bytes: int, worst_case: bool = True) -> int:
    """Bits of one standard (11-bit id) data frame, including worst-case stuff bits."""
    if not (0 <= data_bytes <= 8):
        raise ValueError(f"a CAN 2.0 frame carries 0-8 data bytes, not {data_bytes}")
    bits = 47 + 8 * data_bytes
    if worst_case:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


@dataclass(frozen=True, slots=True)
class TickTraffic:
    """The frames of one control tick."""

    frames: tuple[tuple[str, int], ...]  # (name, data bytes)

    @property
    def bits(self) -> int:
        return sum(frame_bits(n) for _, n in self.frames)

    def load(self, bitrate: int, rate_hz: float) -> float:
        """Fraction of the bus the loop uses at ``rate_hz`` (1.0 = saturated)."""
        return self.bits * rate_hz / bitrate


def tick_traffic(drives: int = 1, profile: DriveProfile | str = "epos4") -> TickTraffic:
    """SYNC + per drive RxPDO1, TxPDO1, TxPDO2 (sizes from the mapping the host writes)."""
    p = drive_profile(profile) if isinstance(profile, str) else profile
    rx = sum(e.bits for e in rx_entries(p)) // 8
    tx1 = sum(e.bits for e in tx1_entries(p)) // 8
    tx2 = sum(e.bits for e in TX2_ENTRIES) // 8
    frames = [("SYNC", 0)]
    for k in range(drives):
        frames += [
            (f"RxPDO1 drive {k + 1}", rx),
            (f"TxPDO1 drive {k + 1}", tx1),
            (f"TxPDO2 drive {k + 1}", tx2),
        ]
    return TickTraffic(tuple(frames))


def heartbeat_load(bitrate: int, drives: int, host_ms: int, drive_ms: int) -> float:
    """Bus fraction of the heartbeats (1 data byte each)."""
    bits_per_s = frame_bits(1) * (1000.0 / host_ms + drives * 1000.0 / drive_ms)
    return bits_per_s / bitrate


def load_table(
    rates_hz: tuple[float, ...] = (200.0, 1000.0), drives: int = 1
) -> list[dict[str, float | int]]:
    """Bus load of the tick at each bit rate and loop rate (worst-case stuffing)."""
    traffic = tick_traffic(drives)
    return [
        {
            "bitrate": bitrate,
            "rate_hz": rate,
            "drives": drives,
            "bits_per_tick": traffic.bits,
            "load_pct": 100.0 * traffic.load(bitrate, rate),
        }
        for bitrate in BITRATES
        for rate in rates_hz
    ]
