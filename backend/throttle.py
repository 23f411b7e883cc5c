"""Limits on how fast clients may ask for expensive or risky things (answered 429).

* :class:`TokenBucket`: a per-session budget of live parameter changes, so a script cannot
  hammer a patient's controller.
* :class:`LoginGuard`: password checks cost 64 MiB and tens of ms of argon2 each. At most a
  few run at once (others wait briefly, then 429); every user name and every client address
  that keeps failing is made to wait longer each time; an unknown user name costs the same
  as a known one (no timing oracle).
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar

from controller.errors import ExotutorError

T = TypeVar("T")


def _lower_priority() -> None:
    """This thread (and the threads argon2 starts from it) at the lowest CPU priority."""
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)


def _is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return address in ("localhost", "testclient")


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
        free_failures: failures of a user name before its back-off starts.
        base_delay_s, max_delay_s: a name's back-off after its free failures: base,
            doubling, capped.
        address_free_failures, address_max_delay_s: the same for a client address, looser
            (a clinic's staff may share one address); loopback is exempt (it is the machine
            itself, or a reverse proxy that forwards the real address).
        forget_s: a name or address with no failure for this long starts afresh.
    """

    def __init__(
        self,
        concurrent: int = 1,
        wait_s: float = 1.0,
        free_failures: int = 5,
        base_delay_s: float = 1.0,
        max_delay_s: float = 300.0,
        address_free_failures: int = 30,
        address_max_delay_s: float = 60.0,
        forget_s: float = 900.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._slots = threading.BoundedSemaphore(concurrent)
        self._pool = ThreadPoolExecutor(
            max_workers=concurrent, thread_name_prefix="argon2", initializer=_lower_priority
        )
        self.wait_s = wait_s
        self.free_failures = free_failures
        self.base_delay_s = base_delay_s
        self.max_delay_s = max_delay_s
        self.address_free_failures = address_free_failures
        self.address_max_delay_s = address_max_delay_s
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
            for key in self._keys(username, address):
                entry = self._failures.get(key)
                if entry is not None and entry.blocked_until > now:
                    raise RateLimitError(
                        "too many failed logins: wait before trying again",
                        entry.blocked_until - now,
                    )

    def run(self, check: Callable[..., T], *args: Any) -> T:
        """Run one password check on the guard's own low-priority threads.

        argon2 takes every core it can for tens of ms; at nice 19 it yields them to the
        event loop (the e-stop) and to the loops, and at most ``concurrent`` run at once.

        Raises:
            RateLimitError: no slot free within ``wait_s``.
        """
        if not self._slots.acquire(timeout=self.wait_s):
            raise RateLimitError("the server is busy checking other logins", 1.0)
        try:
            return self._pool.submit(check, *args).result()
        finally:
            self._slots.release()

    @staticmethod
    def _keys(username: str, address: str) -> list[str]:
        keys = [f"user:{username.lower()}"]
        if not _is_loopback(address):
            keys.append(f"addr:{address}")
        return keys

    def failed(self, username: str, address: str) -> None:
        now = self._clock()
        with self._lock:
            self._expire(now)
            for key in self._keys(username, address):
                entry = self._failures.setdefault(key, _Failures())
                entry.count += 1
                entry.last = now
                by_name = key.startswith("user:")
                free = self.free_failures if by_name else self.address_free_failures
                cap = self.max_delay_s if by_name else self.address_max_delay_s
                over = entry.count - free
                if over > 0:
                    entry.blocked_until = now + min(cap, self.base_delay_s * 2.0 ** (over - 1))

    def succeeded(self, username: str, address: str) -> None:
        """A right password: that name starts afresh (the address keeps its record)."""
        with self._lock:
            self._failures.pop(f"user:{username.lower()}", None)

    def _expire(self, now: float) -> None:
        if len(self._failures) < 10_000:
            stale = [k for k, e in self._failures.items() if now - e.last > self.forget_s]
        else:  # a flood of fresh addresses: keep memory bounded
            stale = sorted(self._failures, key=lambda k: self._failures[k].last)[:5_000]
        for key in stale:
            del self._failures[key]


_lowered = threading.local()
WORKER_NICE = 5
"""How much lower than the event loop a thread that served a login runs: a flood of logins
is then served with the CPU the event loop (the e-stop, the telemetry sockets) leaves."""


def lower_this_thread(nice: int = WORKER_NICE) -> None:
    """Lower the calling worker thread's CPU priority, once per thread (Linux: per thread)."""
    if getattr(_lowered, "done", False):
        return
    _lowered.done = True
    with contextlib.suppress(OSError, AttributeError):
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), nice))
