"""The loop's state channel: shared memory written only by the loop process, never locked.

It holds the latest status, a ring of packed telemetry frames
(:meth:`~controller.runtime.telemetry.TelemetryFrame.pack`) and a ring of safety events. Any
number of readers (:class:`TelemetryReader`, one per consumer: the recorder, each dashboard
client) keep their own cursor; a slow reader loses the oldest frames (it is told how many) and
never slows the loop, which does not know it exists.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.runtime.alarms import EVENT_KINDS, SAFETY_STATES
from controller.runtime.commands import (
    RUN_STATES,
    LoopStatus,
    RunState,
)
from controller.runtime.plant import PlantHealth
from controller.runtime.safety import SafetyEvent
from controller.runtime.telemetry import PACKED_COLUMNS, SCALAR_FIELDS, TelemetryFrame

N_COLUMNS = len(PACKED_COLUMNS)


STATUS_FIELDS: tuple[str, ...] = (
    "run_state",
    "safety_state",
    "tick",
    "step",
    "misses",
    "skipped",
    "lateness_p50_us",
    "lateness_p99_us",
    "lateness_max_us",
    "updated_unix_s",
    "assistance_scale",
)


EVENT_FIELDS: tuple[str, ...] = ("t_s", "tick", "kind", "joint", "value", "limit")
PLANT_FIELDS: tuple[str, ...] = (
    "sequence",
    "written_monotonic_s",
    "heartbeat_age_ms",
    "bus_load_pct",
    "drive_state_bytes",
)
"""The plant's health block (:class:`~controller.runtime.plant.PlantHealth`): a sequence
number, odd while the loop writes it (a reader retries), NaN for None."""
DRIVE_STATE_BYTES = 160


class StateChannel:
    """Shared memory from the loop process (the one writer) to any number of readers.

    Create it in the parent and hand it to the process at spawn time.

    Args:
        frame_capacity: telemetry frames kept (at 200 Hz, 4096 is 20 s).
        event_capacity: safety events kept.
    """

    def __init__(
        self,
        ctx: Any | None = None,
        frame_capacity: int = 4096,
        event_capacity: int = 1024,
    ) -> None:
        ctx = ctx if ctx is not None else mp.get_context("spawn")
        if not (16 <= frame_capacity <= 1 << 22):
            raise ConfigError(
                f"loop.frame_capacity = {frame_capacity}: allowed range is 16-4194304"
            )
        self.frame_capacity = frame_capacity
        self.event_capacity = event_capacity
        self._frames_raw = ctx.RawArray("f", frame_capacity * N_COLUMNS)
        self._frame_count_raw = ctx.RawArray("q", 1)
        self._status_raw = ctx.RawArray("d", len(STATUS_FIELDS))
        self._events_raw = ctx.RawArray("d", event_capacity * len(EVENT_FIELDS))
        self._event_count_raw = ctx.RawArray("q", 1)
        self._plant_raw = ctx.RawArray("d", len(PLANT_FIELDS))
        self._drive_state_raw = ctx.RawArray("c", DRIVE_STATE_BYTES)
        self._views()

    def _views(self) -> None:
        self.frames = np.frombuffer(self._frames_raw, dtype=np.float32).reshape(
            self.frame_capacity, N_COLUMNS
        )
        self.frame_count = np.frombuffer(self._frame_count_raw, dtype=np.int64)
        self.status_block = np.frombuffer(self._status_raw, dtype=np.float64)
        self.events = np.frombuffer(self._events_raw, dtype=np.float64).reshape(
            self.event_capacity, len(EVENT_FIELDS)
        )
        self.event_count = np.frombuffer(self._event_count_raw, dtype=np.int64)
        self.plant_block = np.frombuffer(self._plant_raw, dtype=np.float64)

    def __getstate__(self) -> dict[str, Any]:
        return {
            k: v
            for k, v in self.__dict__.items()
            if k.endswith("_raw") or k in ("frame_capacity", "event_capacity")
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()

    # -- writer (the loop process) --------------------------------------------------------

    def write_frame(self, frame: TelemetryFrame) -> None:
        n = int(self.frame_count[0])
        self.frames[n % self.frame_capacity] = frame.pack()
        self.frame_count[0] = n + 1  # published after the row is complete

    def write_event(self, event: SafetyEvent) -> None:
        n = int(self.event_count[0])
        joint = JOINTS.index(event.joint) if event.joint else -1
        self.events[n % self.event_capacity] = (
            event.t_s,
            event.tick,
            EVENT_KINDS.index(event.kind),
            joint,
            event.value,
            event.limit,
        )
        self.event_count[0] = n + 1

    def write_status(self, status: LoopStatus, keep_percentiles: bool = False) -> None:
        """Publish ``status``; ``keep_percentiles`` leaves the last p50/p99 in place."""
        b = self.status_block
        b[0] = RUN_STATES.index(RunState(status.run_state))
        b[1] = SAFETY_STATES.index(status.safety_state)
        b[2:6] = (status.tick, status.step, status.misses, status.skipped)
        if not keep_percentiles:
            b[6:8] = (status.lateness_p50_us, status.lateness_p99_us)
        b[8] = status.lateness_max_us
        b[9] = time.time()
        b[10] = status.assistance_scale

    def write_plant(self, health: PlantHealth) -> None:
        """Publish what the plant says of its drives (a few times a second)."""
        b = self.plant_block
        text = (health.drive_state or "").encode("utf-8")[:DRIVE_STATE_BYTES]
        b[0] += 1  # odd: being written
        self._drive_state_raw[: len(text)] = text
        b[1] = time.monotonic()
        b[2] = math.nan if health.heartbeat_age_ms is None else health.heartbeat_age_ms
        b[3] = math.nan if health.bus_load_pct is None else health.bus_load_pct
        b[4] = len(text) if health.drive_state is not None else -1
        b[0] += 1

    # -- readers -----------------------------------------------------------------------------

    def status(self, controller: str = "", params: Mapping[str, Any] | None = None) -> LoopStatus:
        """The latest status the loop wrote (the percentiles are refreshed every 200 ticks)."""
        b = self.status_block.copy()
        return LoopStatus(
            run_state=RUN_STATES[int(b[0])].value,
            safety_state=SAFETY_STATES[int(b[1])],
            tick=int(b[2]),
            step=int(b[3]),
            misses=int(b[4]),
            skipped=int(b[5]),
            lateness_p50_us=float(b[6]),
            lateness_p99_us=float(b[7]),
            lateness_max_us=float(b[8]),
            controller=controller,
            controller_params=dict(params or {}),
            assistance_scale=float(b[10]),
        )

    def plant_health(self) -> PlantHealth | None:
        """What the plant last said of its drives, its heartbeat age brought up to now
        (None: the plant reports nothing, e.g. the simulator)."""
        for _ in range(8):
            b = self.plant_block.copy()
            if int(b[0]) % 2:
                continue
            text = bytes(self._drive_state_raw[: max(0, int(b[4]))])
            if self.plant_block[0] != b[0]:
                continue
            if b[0] == 0:
                return None
            age = None if math.isnan(b[2]) else float(b[2]) + 1e3 * (time.monotonic() - b[1])
            return PlantHealth(
                text.decode("utf-8", "replace") if b[4] >= 0 else None,
                age,
                None if math.isnan(b[3]) else float(b[3]),
            )
        return None

    def latest_swing_frame(self) -> TelemetryFrame | None:
        """The newest frame of a swing (sub-phase above 0) still in the ring, or None: in
        stance the robot is transparent, and what it will apply at the next toe-off is what
        it applied in the last swing."""
        column = SCALAR_FIELDS.index("subphase")
        n = int(self.frame_count[0])
        for back in range(1, min(n, self.frame_capacity - 1) + 1):
            row = self.frames[(n - back) % self.frame_capacity].copy()
            if int(self.frame_count[0]) - (n - back) >= self.frame_capacity - 1:
                return None  # overwritten while read
            if int(row[column]) != 0:
                return TelemetryFrame.unpack(row)
        return None

    def latest_frame(self) -> TelemetryFrame | None:
        """The newest frame, or None before the first tick."""
        for _ in range(3):
            n = int(self.frame_count[0])
            if n == 0:
                return None
            row = self.frames[(n - 1) % self.frame_capacity].copy()
            if int(self.frame_count[0]) - n < self.frame_capacity - 1:
                return TelemetryFrame.unpack(row)
        return None


class TelemetryReader:
    """One consumer's cursor on the state channel (recorder, a dashboard client ...).

    ``read()`` returns the frames written since the last call as packed rows, oldest first;
    :attr:`dropped` counts the frames this reader lost by falling more than a ring behind.
    """

    def __init__(self, channel: StateChannel, from_start: bool = False) -> None:
        self.channel = channel
        self.cursor = 0 if from_start else int(channel.frame_count[0])
        self.event_cursor = 0 if from_start else int(channel.event_count[0])
        self.dropped = 0

    def read(self) -> NDArray[np.float32]:
        """New rows, shape (n, len(PACKED_COLUMNS)) (columns: ``PACKED_COLUMNS``)."""
        ch = self.channel
        cap = ch.frame_capacity
        end = int(ch.frame_count[0])
        first = max(self.cursor, end - cap + 1)
        self.dropped += first - self.cursor
        idx = np.arange(first, end)
        rows = ch.frames[idx % cap].copy()
        after = int(ch.frame_count[0])
        valid = idx > after - cap  # rows the writer may have overwritten meanwhile are dropped
        self.dropped += int(np.count_nonzero(~valid))
        self.cursor = end
        return rows[valid]

    def frames(self) -> list[TelemetryFrame]:
        return [TelemetryFrame.unpack(row) for row in self.read()]

    def events(self) -> list[SafetyEvent]:
        """Safety events since the last call (oldest first)."""
        ch = self.channel
        end = int(ch.event_count[0])
        first = max(self.event_cursor, end - ch.event_capacity)
        out = []
        for i in range(first, end):
            t_s, tick, kind, joint, value, limit = ch.events[i % ch.event_capacity]
            name = JOINTS[int(joint)] if joint >= 0 else ""
            kind_name = EVENT_KINDS[int(kind)]
            where = f" at the {name}" if name else ""
            limit_text = "" if math.isnan(limit) else f" (limit {limit:g})"
            out.append(
                SafetyEvent(
                    float(t_s),
                    int(tick),
                    kind_name,
                    name,
                    float(value),
                    float(limit),
                    f"{kind_name}{where}"
                    + ("" if math.isnan(value) else f": {value:g}{limit_text}"),
                )
            )
        self.event_cursor = end
        return out
