"""Limits on how fast clients may ask for expensive or risky things (answered 429).

* :class:`TokenBucket`: a per-session budget of live parameter changes, so a script cannot
  hammer a patient's controller.
* :class:`LoginGuard`: password checks cost 64 MiB and tens of ms of argon2 each. At most a
  few run at once (others wait briefly, then 429); every user name and every client address
  that keeps failing is made to wait longer each time; an unknown user name costs the same
  as a known one (no timing oracle).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from controller.errors import ExotutorError


class RateLimitError(ExotutorError):
    """Too many requests of this kind for now (HTTP 429 with ``Retry-After``)."""

    def __init__(self, message: str, retry_after_s: float) -> None:
        super().__init__(message)
        self.retry_after_s = max(1, math.ceil(retry_after_s))


class TokenBucket:
    """``rate_per_s`` events a second on average, bursts of ``burst``; thread-safe."""

    def __init__(
        self, rate_per_s: float, burst: float, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.rate_per_s = rate_per_s
        self.burst = burst
        self._clock = clock
        self._tokens = burst
        self._at = clock()
        self._lock = threading.Lock()

    def take(self, what: str) -> None:
        """Spend one token.

        Raises:
            RateLimitError: none left (says when the next one comes).
        """
        with self._lock:
            now = self._clock()
            self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate_per_s)
            self._at = now
            if self._tokens < 1.0:
                wait = (1.0 - self._tokens) / self.rate_per_s
                raise RateLimitError(
                    f"{what}: at most {self.rate_per_s:g} per second (bursts of "
                    f"{self.burst:g}); try again in {wait:.1f} s",
                    wait,
                )
            self._tokens -= 1.0


@dataclass
class _Failures:
    count: int = 0
    blocked_until: float = 0.0
    last: float = 0.0


class LoginGuard:
    """Concurrency and back-off for password checks.

    Args:
        concurrent: argon2 checks at once.
        wait_s: how long a login waits for a free slot before 429.
        free_failures: failures of a name or an address before back-off starts.
        base_delay_s, max_delay_s: back-off after the free failures: base, doubling, capped.
        forget_s: a name or address with no failure for this long starts afresh.
    """

    def __init__(
        self,
        concurrent: int = 2,
        wait_s: float = 1.0,
        free_failures: int = 5,
        base_delay_s: float = 1.0,
        max_delay_s: float = 300.0,
        forget_s: float = 900.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._slots = threading.BoundedSemaphore(concurrent)
        self.wait_s = wait_s
        self.free_failures = free_failures
        self.base_delay_s = base_delay_s
        self.max_delay_s = max_delay_s
        self.forget_s = forget_s
        self._clock = clock
        self._failures: dict[str, _Failures] = {}
        self._lock = threading.Lock()

    def check_allowed(self, username: str, address: str) -> None:
        """Refuse before any work a name or address still in its back-off.

        Raises:
            RateLimitError: with the seconds left.
        """
        now = self._clock()
        with self._lock:
            for key in (f"user:{username.lower()}", f"addr:{address}"):
                entry = self._failures.get(key)
                if entry is not None and entry.blocked_until > now:
                    raise RateLimitError(
                        "too many failed logins: wait before trying again",
                        entry.blocked_until - now,
                    )

    @contextmanager
    def slot(self) -> Iterator[None]:
        """Hold one of the few password-check slots.

        Raises:
            RateLimitError: none free within ``wait_s``.
        """
        if not self._slots.acquire(timeout=self.wait_s):
            raise RateLimitError("the server is busy checking other logins", 1.0)
        try:
            yield
        finally:
            self._slots.release()

    def failed(self, username: str, address: str) -> None:
        now = self._clock()
        with self._lock:
            self._expire(now)
            for key in (f"user:{username.lower()}", f"addr:{address}"):
                entry = self._failures.setdefault(key, _Failures())
                entry.count += 1
                entry.last = now
                over = entry.count - self.free_failures
                if over > 0:
                    delay = min(self.max_delay_s, self.base_delay_s * 2.0 ** (over - 1))
                    entry.blocked_until = now + delay

    def succeeded(self, username: str, address: str) -> None:
        with self._lock:
            self._failures.pop(f"user:{username.lower()}", None)
            self._failures.pop(f"addr:{address}", None)

    def _expire(self, now: float) -> None:
        if len(self._failures) < 10_000:
            stale = [k for k, e in self._failures.items() if now - e.last > self.forget_s]
        else:  # a flood of fresh addresses: keep memory bounded
            stale = sorted(self._failures, key=lambda k: self._failures[k].last)[:5_000]
        for key in stale:
            del self._failures[key]
