"""Loop timing benchmark: a fixed-impedance session in a loop process, optionally beside a
second process that consumes its telemetry the way the web server would."""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Mapping
from typing import Any

from controller.errors import ConfigError
from controller.runtime.channel import StateChannel, TelemetryReader
from controller.runtime.commands import (
    GetStatus,
    Start,
)
from controller.runtime.loop_process import LoopConfig, LoopProcess, LoopProcessError
from controller.runtime.telemetry import PACKED_COLUMNS
from controller.sim.simulator import SimulationSetup


def _stream(channel: StateChannel, stop: Any, counter: Any, period_s: float) -> None:
    """A dashboard's telemetry stream: every frame as JSON and MessagePack, as it comes."""
    import json

    import msgpack

    reader = TelemetryReader(channel)
    names = PACKED_COLUMNS
    while not stop.is_set():
        rows = reader.read()
        for row in rows:
            frame = dict(zip(names, row.tolist(), strict=True))
            json.dumps(frame)
            msgpack.packb(frame)
        with counter.get_lock():
            counter.value += len(rows)
        time.sleep(period_s)


class TelemetryStreamer:
    """A second process that consumes the loop's telemetry the way the web server would.

    It reads every frame from the state channel and encodes it as JSON and MessagePack, so
    a benchmark can show that a busy consumer in another process does not disturb the loop.

    Args:
        channel: the loop's state channel.
        period_s: how often it wakes up to read (the server's batching period), s.
    """

    def __init__(self, channel: StateChannel, period_s: float = 0.005) -> None:
        ctx = mp.get_context("spawn")
        self._stop = ctx.Event()
        self._count = ctx.Value("q", 0)
        self._process = ctx.Process(
            target=_stream,
            args=(channel, self._stop, self._count, period_s),
            name="exotutor-telemetry-stream",
            daemon=True,
        )

    @property
    def frames(self) -> int:
        """Frames encoded so far."""
        return int(self._count.value)

    def start(self) -> TelemetryStreamer:
        self._process.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._process.join(5.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(2.0)

    def __enter__(self) -> TelemetryStreamer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def benchmark_loop(
    rate_hz: float,
    duration_s: float,
    plant: str = "can-emulator",
    *,
    stream: bool = False,
    spin_s: float = 0.0003,
    progress: Any | None = None,
    plant_options: Mapping[str, Any] | None = None,
    realtime_priority: int | None = None,
) -> dict[str, Any]:
    """Run a fixed-impedance session in a loop process and report how well it kept time.

    Args:
        rate_hz: loop rate (50-2000 Hz).
        duration_s: length of the run, s.
        plant: ``sim`` or ``can-emulator``.
        stream: run a :class:`TelemetryStreamer` beside it.
        spin_s: sleep-then-spin margin (0: sleep only, the baseline).
        progress: ``progress(done_ticks, total_ticks)`` while it runs.
        realtime_priority: SCHED_FIFO priority of the loop process (None: normal).
        plant_options: options of the plant (``can-emulator``: the drive is emulated in a
            child process of the loop process, on a private ``exotutor-unix`` bus, so the
            loop process holds only what an installation runs).

    Returns:
        ``{"rate_hz", "lateness_p50_us", "lateness_p99_us", "misses", "ticks", "skipped",
        "lateness_max_us", "plant", "duration_s", "stream", "frames_streamed",
        "safety_state", "realtime_priority"}``.

    Raises:
        ConfigError: a rate, duration or plant out of range.
        LoopProcessError: the loop process failed.
    """
    if not (0.1 <= duration_s <= 3600.0):
        raise ConfigError(f"duration = {duration_s}: allowed range is 0.1-3600 s")
    if plant not in ("sim", "can-emulator"):
        raise ConfigError(f"plant = {plant!r}: allowed values are sim, can-emulator")
    setup = SimulationSetup(control_rate_hz=rate_hz)
    ticks = max(1, round(rate_hz * duration_s))
    config = LoopConfig(
        setup=setup,
        plant=plant,
        plant_options=dict(plant_options or {}),
        max_ticks=ticks,
        spin_s=spin_s,
        autostart=False,
        realtime_priority=realtime_priority,
    )
    streamed = 0
    with LoopProcess(config) as proc:
        streamer = TelemetryStreamer(proc.channel).start() if stream else None
        try:
            reply = proc.command(Start())
            if not reply.ok:
                raise LoopProcessError(reply.message)
            deadline = time.monotonic() + 2.0 * duration_s + 30.0
            while time.monotonic() < deadline:
                status = proc.channel.status()
                if progress is not None:
                    progress(min(status.tick, ticks), ticks)
                if status.run_state in ("finished", "stopped") or not proc.alive:
                    break
                time.sleep(0.05)
            final = proc.command(GetStatus()).status
        finally:
            if streamer is not None:
                streamed = streamer.frames
                streamer.close()
    assert final is not None
    return {
        "rate_hz": rate_hz,
        "lateness_p50_us": final.lateness_p50_us,
        "lateness_p99_us": final.lateness_p99_us,
        "misses": final.misses,
        "ticks": final.tick,
        "skipped": final.skipped,
        "lateness_max_us": final.lateness_max_us,
        "plant": plant,
        "duration_s": duration_s,
        "stream": stream,
        "frames_streamed": streamed,
        "safety_state": final.safety_state,
        "realtime_priority": realtime_priority,
    }
