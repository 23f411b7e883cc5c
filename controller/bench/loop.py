"""Loop timing benchmark: a session in a loop process, judged against the machine's floor.

* :func:`benchmark_loop` — a fixed-impedance (or any controller's) session in a loop process,
  optionally beside a second process that consumes its telemetry the way the web server
  would, and optionally with live changes (weights, controller parameters, an estimator
  change, a controller replacement) sent through the command channel as the server sends
  them.
* :func:`floor_loop` — the machine's floor: a do-nothing loop with the same pacer, clock,
  priority and CPU, run in a process of its own for half the ticks just before the session and
  half just after it, so the session's misses are read against what this machine does
  to any loop in the same minutes (``floor_misses``, ``floor_p99_us``).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.errors import ConfigError
from controller.runtime.channel import StateChannel, TelemetryReader
from controller.runtime.commands import (
    Command,
    GetStatus,
    SetControllerParams,
    SetWeights,
    Start,
)
from controller.runtime.loop_process import (
    LoopConfig,
    LoopProcess,
    LoopProcessError,
    set_realtime_priority,
)
from controller.runtime.realtime import default_loop_cpu, pin_to_cpu
from controller.runtime.telemetry import PACKED_COLUMNS
from controller.runtime.timing import MonotonicClock, Pacer
from controller.system.setup import SimulationSetup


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


def _floor(
    rate_hz: float, ticks: int, spin_s: float, priority: int | None, cpu: int | None, conn: Any
) -> None:
    """The floor process: ``ticks`` ticks of nothing, paced as the loop is paced."""
    if priority is not None:
        set_realtime_priority(priority)
    if cpu is not None:
        pin_to_cpu(cpu)
    pacer = Pacer(1.0 / rate_hz, MonotonicClock(spin_s))
    lateness = np.zeros(ticks)
    pacer.start()
    for k in range(ticks):
        lateness[k] = pacer.wait()
        pacer.end_tick()
    conn.send(
        {"ticks": ticks, "misses": pacer.misses, "skipped": pacer.skipped, "lateness_s": lateness}
    )
    conn.close()


def floor_loop(
    rate_hz: float,
    ticks: int,
    spin_s: float = 0.0003,
    realtime_priority: int | None = None,
    cpu: int | None = None,
) -> dict[str, Any]:
    """A do-nothing loop with the loop's pacer, clock, priority and CPU, in its own process.

    Returns:
        ``{"ticks", "misses", "skipped", "lateness_s"}`` (the lateness of every tick, s).

    Raises:
        LoopProcessError: the process did not report.
    """
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    process = ctx.Process(
        target=_floor,
        args=(rate_hz, ticks, spin_s, realtime_priority, cpu, child),
        name="exotutor-loop-floor",
        daemon=True,
    )
    process.start()
    child.close()
    try:
        if not parent.poll(ticks / rate_hz * 3.0 + 30.0):
            raise LoopProcessError("the floor loop did not report")
        result: dict[str, Any] = parent.recv()
    finally:
        process.join(5.0)
        if process.is_alive():
            process.terminate()
            process.join(2.0)
    return result


def _merge_floor(parts: list[dict[str, Any]]) -> dict[str, Any]:
    lateness = np.concatenate([p["lateness_s"] for p in parts])
    ticks = int(sum(p["ticks"] for p in parts))
    return {
        "floor_ticks": ticks,
        "floor_misses": int(sum(p["misses"] for p in parts)),
        "floor_skipped": int(sum(p["skipped"] for p in parts)),
        "floor_p50_us": float(np.percentile(lateness, 50.0) * 1e6) if ticks else math.nan,
        "floor_p99_us": float(np.percentile(lateness, 99.0) * 1e6) if ticks else math.nan,
        "floor_max_us": float(lateness.max() * 1e6) if ticks else math.nan,
    }


CHANGE_KINDS: tuple[str, ...] = ("weights", "parameters", "estimator", "replacement")
"""The kinds of live change ``--changes`` makes, each as the server sends it."""


def _change_cycle(i: int) -> list[tuple[str, Command]]:
    """The ``i``-th round of live changes on an MPC session: weights, a live parameter, an
    estimator change (a rebuild), and a controller replacement there and back."""
    odd = i % 2 == 1
    return [
        ("weights", SetWeights(alpha=1.0 + 0.1 * (i % 5), beta=0.01 * (1 + i % 3))),
        ("parameters", SetControllerParams({"stiffness_max_nm_per_rad": 90.0 if odd else 120.0})),
        ("estimator", SetControllerParams({"estimator": "kalman" if odd else "augmented"})),
        ("replacement", SetControllerParams({}, kind="optimal")),
        ("replacement", SetControllerParams({}, kind="mpc")),
    ]


@dataclass(slots=True)
class _Change:
    kind: str
    first_tick: int  # the status's tick just before it was sent
    applied_tick: int  # the reply's tick: the change is in force from here
    ok: bool


NEAR_CHANGE_S = 0.1
"""A miss counts as near a change from the moment it is sent to this long after it is in force."""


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
    floor: bool = True,
    changes: int = 0,
    controller: str | None = None,
    pin: bool = False,
    lock: bool = False,
) -> dict[str, Any]:
    """Run a session in a loop process and report how well it kept time, beside the floor.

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
        floor: also run :func:`floor_loop` for as many ticks (half before, half after).
        changes: make this many live changes of each kind (:data:`CHANGE_KINDS`; the
            replacement goes there and back, so twice this many), spread over the middle
            80 % of the run, and count the misses near each (:data:`NEAR_CHANGE_S`).
        controller: the session's controller kind (default ``fixed``; ``mpc`` with changes).
        pin: pin the loop (and the floor) to one CPU and the emulator to the others, where
            there are several (:func:`~controller.runtime.realtime.default_loop_cpu`). Off
            by default, as a session runs: on the shared 2-core machine a pinned loop or
            emulator could not leave a CPU that other real-time work had taken.
        lock: lock the loop process's memory (:attr:`LoopConfig.lock_memory`).

    Returns:
        ``{"rate_hz", "lateness_p50_us", "lateness_p99_us", "misses", "ticks", "skipped",
        "lateness_max_us", "plant", "duration_s", "stream", "frames_streamed",
        "safety_state", "realtime_priority", "controller", "cpus"}``; with the floor also
        ``"floor_ticks", "floor_misses", "floor_skipped", "floor_p50_us", "floor_p99_us",
        "floor_max_us"``; with changes also ``"changes"`` (per kind, applied),
        ``"changes_refused"``, ``"misses_near_changes"`` (and ``..._by_kind``),
        ``"ticks_near_changes"`` and ``"floor_expected_near_changes"`` (the floor's miss rate
        times those ticks).

    Raises:
        ConfigError: a rate, duration or plant out of range.
        LoopProcessError: the loop process failed.
    """
    if not (0.1 <= duration_s <= 3600.0):
        raise ConfigError(f"duration = {duration_s}: allowed range is 0.1-3600 s")
    if plant not in ("sim", "can-emulator"):
        raise ConfigError(f"plant = {plant!r}: allowed values are sim, can-emulator")
    if not (0 <= changes <= 1000):
        raise ConfigError(f"changes = {changes}: allowed range is 0-1000")
    kind = controller or ("mpc" if changes else "fixed")
    setup = SimulationSetup(control_rate_hz=rate_hz)
    ticks = max(1, round(rate_hz * duration_s))
    config = LoopConfig(
        setup=setup,
        plant=plant,
        plant_options=dict(plant_options or {}),
        controller=kind,
        max_ticks=ticks,
        spin_s=spin_s,
        autostart=False,
        realtime_priority=realtime_priority,
        loop_cpu=default_loop_cpu() if pin else None,
        lock_memory=lock,
    )
    floor_parts: list[dict[str, Any]] = []
    streamed = 0
    done: list[_Change] = []
    series: list[tuple[int, int]] = []  # (tick, misses) as the status showed them
    with LoopProcess(config) as proc:
        if floor:  # after the loop process's warm-up, so the two do not overlap
            floor_parts.append(
                floor_loop(rate_hz, ticks // 2, spin_s, realtime_priority, config.loop_cpu)
            )
        streamer = TelemetryStreamer(proc.channel).start() if stream else None
        try:
            reply = proc.command(Start())
            if not reply.ok:
                raise LoopProcessError(reply.message)
            plan = [c for i in range(changes) for c in _change_cycle(i)]
            at = [ticks * (0.1 + 0.8 * (i + 0.5) / len(plan)) for i in range(len(plan))]
            block = proc.channel.status_block
            deadline = time.monotonic() + 2.0 * duration_s + 30.0
            while time.monotonic() < deadline:
                tick, misses = int(block[2]), int(block[4])
                series.append((tick, misses))
                if progress is not None:
                    progress(min(tick, ticks), ticks)
                status = proc.channel.status()
                if status.run_state in ("finished", "stopped") or not proc.alive:
                    break
                if plan and tick >= at[len(done)]:
                    name, command = plan[len(done)]
                    answer = proc.command(command)
                    applied = answer.status.tick if answer.status is not None else tick
                    done.append(_Change(name, tick, applied, answer.ok))
                    if len(done) == len(plan):
                        plan = []
                time.sleep(0.01 if changes else 0.05)
            final = proc.command(GetStatus()).status
        finally:
            if streamer is not None:
                streamed = streamer.frames
                streamer.close()
        if floor:
            floor_parts.append(
                floor_loop(rate_hz, ticks - ticks // 2, spin_s, realtime_priority, config.loop_cpu)
            )
    assert final is not None
    extra: dict[str, Any] = _merge_floor(floor_parts) if floor else {}
    if changes:
        extra.update(
            _near_changes(
                done, series, rate_hz, extra.get("floor_misses"), extra.get("floor_ticks")
            )
        )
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
        "controller": kind,
        "cpus": os.cpu_count(),
        "loop_cpu": config.loop_cpu,
        **extra,
    }


def _near_changes(
    done: list[_Change],
    series: list[tuple[int, int]],
    rate_hz: float,
    floor_misses: int | None,
    floor_ticks: int | None,
) -> dict[str, Any]:
    """Misses from each change's sending to :data:`NEAR_CHANGE_S` after it took effect, read
    from the status series (sampled every 10 ms: a window is widened to the samples around
    it), and what the floor's miss rate predicts for as many ticks."""
    ticks = np.array([t for t, _ in series] or [0])
    misses = np.array([m for _, m in series] or [0])
    after = round(NEAR_CHANGE_S * rate_hz)
    windows = [(c.first_tick, c.applied_tick + after) for c in done]
    merged: list[list[int]] = []
    for low, high in sorted(windows):
        if merged and low <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], high)
        else:
            merged.append([low, high])

    def misses_in(low: int, high: int) -> int:
        i = max(int(np.searchsorted(ticks, low, side="right")) - 1, 0)
        j = min(int(np.searchsorted(ticks, high, side="left")), len(ticks) - 1)
        return int(misses[j] - misses[i])

    by_kind = {kind: 0 for kind in CHANGE_KINDS}
    counts = {kind: 0 for kind in CHANGE_KINDS}
    for change, (low, high) in zip(done, windows, strict=True):
        by_kind[change.kind] += misses_in(low, high)
        counts[change.kind] += int(change.ok)
    near_ticks = sum(high - low for low, high in merged)
    rate = floor_misses / floor_ticks if floor_misses is not None and floor_ticks else math.nan
    return {
        "changes": counts,
        "changes_refused": sum(not c.ok for c in done),
        "misses_near_changes": sum(misses_in(low, high) for low, high in merged),
        "misses_near_changes_by_kind": by_kind,
        "ticks_near_changes": near_ticks,
        "floor_expected_near_changes": rate * near_ticks,
    }
