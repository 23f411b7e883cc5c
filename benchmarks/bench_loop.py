"""The real-time loop in its own process, on the emulated CAN plant, and the CAN bus load.

Timing at 200 Hz and 1 kHz, alone, with a second process streaming the telemetry (JSON +
MessagePack of every frame, as the web server does), and alone under SCHED_FIFO, against a
baseline run the same way but waiting with plain ``time.sleep`` (no spin before the
deadline). The bus load is both
computed (CAN 2.0A frame bits with worst-case stuffing) and counted: a third bus on the
virtual channel records every frame of a short CAN-plant run.

``python -m benchmarks --loop-duration 2`` keeps it short; the issue's 60 s runs are
``exotutor bench loop --rate 200|1000 --duration 60 [--stream]``.
"""

from __future__ import annotations

import uuid

import can
import numpy as np

from controller.bench.loop import benchmark_loop
from controller.hardware.busload import frame_bits, heartbeat_load, load_table, tick_traffic
from controller.hardware.emulator import DriveEmulator
from controller.hardware.settings import CanSettings
from controller.runtime.plant import make_plant
from controller.system.setup import SimulationSetup


def measured_bits_per_tick(ticks: int = 200) -> tuple[float, float]:
    """(frames, bits) per tick counted on the bus during a CAN-plant run.

    Only the cyclic frames (SYNC, PDOs): the heartbeats are per second, not per tick, and
    this run goes faster than real time.
    """
    settings = CanSettings(channel=f"bench-{uuid.uuid4().hex[:8]}", tpdo_timeout_s=0.2)
    setup = SimulationSetup(seed=1)
    sniffer = can.Bus(interface="virtual", channel=settings.channel)
    try:
        with DriveEmulator(setup, settings) as emulator:
            plant = make_plant("can", setup, settings=settings, encoders=emulator.encoders)
            frames = []
            with plant:
                plant.start()
                while sniffer.recv(timeout=0.0) is not None:  # drop the bring-up traffic
                    pass
                for _ in range(ticks):
                    plant.step(np.array([0.0, 1.0, 0.0]))
                while (msg := sniffer.recv(timeout=0.0)) is not None:
                    if 0x080 <= msg.arbitration_id < 0x580:  # SYNC, EMCY and PDOs only
                        frames.append(msg)
    finally:
        sniffer.shutdown()
    bits = sum(frame_bits(len(m.data)) for m in frames)
    return len(frames) / ticks, bits / ticks


def bench_loop(duration_s: float = 1.5) -> dict[str, float]:
    rows: dict[str, float] = {}
    base = benchmark_loop(200.0, duration_s, "can-emulator", spin_s=0.0)
    rows["200Hz baseline sleep-only p50_us"] = base["lateness_p50_us"]
    rows["200Hz baseline sleep-only p99_us"] = base["lateness_p99_us"]
    for rate in (200.0, 1000.0):
        for stream, priority in ((False, None), (True, None), (False, 50)):
            r = benchmark_loop(
                rate, duration_s, "can-emulator", stream=stream, realtime_priority=priority
            )
            tag = f"{rate:g}Hz {'+stream' if stream else 'alone'}"
            tag += " SCHED_FIFO" if priority else ""
            rows[f"{tag} p50_us"] = r["lateness_p50_us"]
            rows[f"{tag} p99_us"] = r["lateness_p99_us"]
            rows[f"{tag} misses"] = float(r["misses"])
            rows[f"{tag} ticks"] = float(r["ticks"])
            if stream:
                rows[f"{tag} frames streamed"] = float(r["frames_streamed"])
            if rate == 200.0 and not stream and priority is None:
                rows["200Hz p50 baseline/ours"] = base["lateness_p50_us"] / max(
                    r["lateness_p50_us"], 1.0
                )
    frames, bits = measured_bits_per_tick()
    rows["bus frames per tick (counted)"] = frames
    rows["bus bits per tick (counted, worst-case stuffing)"] = bits
    rows["bus bits per tick (computed)"] = float(tick_traffic(1).bits)
    for row in load_table():
        rows[f"bus load {row['bitrate'] // 1000}k @{row['rate_hz']:g}Hz %"] = row["load_pct"]
    defaults = CanSettings()
    rows["heartbeats load 500k %"] = 100.0 * heartbeat_load(
        500_000, 1, defaults.host_heartbeat_ms, defaults.drive_heartbeat_ms
    )
    return rows
