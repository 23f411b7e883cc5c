"""Clocks and the pacer of the real-time loop: absolute deadlines, sleep-then-spin, a lateness histogram.

Deadlines are absolute (``t0 + k T``), never "sleep one period", so jitter does not
accumulate. :class:`MonotonicClock` sleeps until ``spin_s`` before the deadline and then spins
(plain sleeping overshoots by tens of microseconds, docs/architecture.md), :class:`ManualClock`
makes tests instant. :class:`Pacer` counts a *miss* when a tick's work ends after the next
deadline and *skips* deadlines that have already passed (it runs the newest one instead of
bursting to catch up); lateness goes into a 1 us histogram, so p50/p99 cost nothing per tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from controller.errors import ConfigError

SPIN_S = 0.0003
"""Sleep until this long before a deadline, then spin (measured: p99 lateness 0.1 ms at 1 kHz on 2 cores)."""


class Clock(Protocol):
    """Where the loop reads the time and waits for its deadlines (seconds, monotonic)."""

    def now(self) -> float: ...

    def sleep_until(self, deadline: float) -> None: ...


class MonotonicClock:
    """``time.perf_counter`` with sleep-then-spin waiting.

    Args:
        spin_s: how long before a deadline to stop sleeping and spin, s (0: sleep only).
    """

    def __init__(self, spin_s: float = SPIN_S) -> None:
        if not (0.0 <= spin_s <= 0.01):
            raise ConfigError(f"loop.spin_s = {spin_s}: allowed range is 0-0.01 s")
        self.spin_s = spin_s

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.perf_counter() - self.spin_s
        if remaining > 0.0:
            time.sleep(remaining)
        while time.perf_counter() < deadline:
            pass


class ManualClock:
    """A clock that only moves when told to: waiting jumps to the deadline (tests, batch runs)."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = t0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        self.t = max(self.t, deadline)

    def advance(self, seconds: float) -> None:
        """Time spent working (e.g. to make a tick overrun in a test)."""
        self.t += seconds


class LatenessHistogram:
    """Lateness of every tick in 1 µs bins (up to ``max_us``; beyond goes to the last bin)."""

    def __init__(self, max_us: int = 100_000) -> None:
        self._counts = np.zeros(max_us + 1, dtype=np.int64)
        self._max_us = max_us
        self.count = 0
        self.max_s = 0.0

    def add(self, lateness_s: float) -> None:
        us = int(lateness_s * 1e6)
        self._counts[min(max(us, 0), self._max_us)] += 1
        self.count += 1
        if lateness_s > self.max_s:
            self.max_s = lateness_s

    def percentile_us(self, p: float) -> float:
        """The ``p``-th percentile (0-100), µs (bin resolution); NaN before any tick."""
        if self.count == 0:
            return math.nan
        rank = math.ceil(p / 100.0 * self.count)
        return float(np.searchsorted(np.cumsum(self._counts), max(rank, 1)))


class Pacer:
    """Absolute deadlines ``t0 + k period`` on an injected clock.

    ``wait()`` before each tick returns its lateness; ``end_tick()`` after it counts a miss
    when the work ran past the next deadline. Deadlines already a whole period in the past
    are skipped (counted), so an overrun does not turn into a burst of ticks.
    """

    def __init__(self, period_s: float, clock: Clock) -> None:
        if not (1e-4 <= period_s <= 1.0):
            raise ConfigError(f"loop period = {period_s} s: allowed range is 0.0001-1 s")
        self.period_s = period_s
        self.clock = clock
        self.lateness = LatenessHistogram()
        self.misses = 0
        self.skipped = 0
        self.ticks = 0
        self._t0 = 0.0
        self._k = 0
        self._deadline = 0.0

    def start(self) -> None:
        self._t0 = self.clock.now()
        self._k = 0

    def wait(self) -> float:
        """Wait for the next deadline; its lateness, s."""
        deadline = self._t0 + self._k * self.period_s
        now = self.clock.now()
        if now - deadline >= self.period_s:
            behind = int((now - deadline) // self.period_s)
            self.skipped += behind
            self._k += behind
            deadline = self._t0 + self._k * self.period_s
        else:
            self.clock.sleep_until(deadline)
            now = self.clock.now()
        self._deadline = deadline
        self._k += 1
        self.ticks += 1
        late = now - deadline
        self.lateness.add(late)
        return late

    def end_tick(self) -> bool:
        """True (and a miss counted) if the tick's work ended after the next deadline."""
        overran = self.clock.now() > self._deadline + self.period_s
        self.misses += overran
        return overran

    @property
    def deadline(self) -> float:
        """The deadline of the tick in progress (clock time)."""
        return self._deadline


@dataclass(frozen=True, slots=True)
class TimingSummary:
    """How well a run kept time (the JSON of ``exotutor bench loop``)."""

    rate_hz: float
    ticks: int
    misses: int
    skipped: int
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float

    @classmethod
    def of(cls, pacer: Pacer) -> TimingSummary:
        h = pacer.lateness
        return cls(
            rate_hz=1.0 / pacer.period_s,
            ticks=pacer.ticks,
            misses=pacer.misses,
            skipped=pacer.skipped,
            lateness_p50_us=h.percentile_us(50.0),
            lateness_p99_us=h.percentile_us(99.0),
            lateness_max_us=h.max_s * 1e6,
        )

    def as_dict(self) -> dict[str, float | int]:
        return {
            "rate_hz": self.rate_hz,
            "lateness_p50_us": self.lateness_p50_us,
            "lateness_p99_us": self.lateness_p99_us,
            "misses": self.misses,
            "ticks": self.ticks,
            "skipped": self.skipped,
            "lateness_max_us": self.lateness_max_us,
        }
