"""Limits on how fast clients may ask for expensive or risky things (answered 429).

* :class:`TokenBucket`: a per-session budget of live parameter changes, so a script cannot
  hammer a patient's controller.
* :class:`LoginGuard`: password checks cost 64 MiB and tens of ms of argon2 each. At most a
  few run at once, shared fairly between client addresses (others wait briefly, then 429);
  every (user name, client address) that keeps failing, and more loosely every address, is
  made to wait longer each time, so nobody can lock a therapist out from elsewhere; a name
  that keeps failing is reported to the admins, not locked; an unknown user name costs the
  same as a known one (no timing oracle).
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import os
import threading
import time
from collections import deque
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


@dataclass
class NameUnderAttack:
    """A user name that keeps failing to log in (reported to the admins, never locked)."""

    username: str
    failures: int
    addresses: list[str]
    since: float
    last: float
    reported_at_failures: int = 0


class _FairSlots:
    """``concurrent`` slots shared round-robin between client addresses, and one more kept
    for addresses with a clean record.

    A flood from one address waits behind itself: each address queues at most
    ``per_key_waiting`` requests (more answer 429 at once), a freed slot goes to the address
    that has waited longest for its turn, and an address with no failed login on record goes
    before every address that has some and may also use the reserved slot. A login from a
    clean address then never waits behind a flood's check, however many it keeps waiting.
    """

    def __init__(self, concurrent: int, per_key_waiting: int, total_waiting: int) -> None:
        self._cond = threading.Condition()
        self._free = concurrent
        self._reserved = 1  # for clean addresses only
        self.per_key_waiting = per_key_waiting
        self.total_waiting = total_waiting
        self._queues: dict[str, deque[object]] = {}
        # addresses with someone waiting, in turn order: [clean, with failures on record]
        self._turns: tuple[deque[str], deque[str]] = (deque(), deque())
        self._class: dict[str, int] = {}
        self._waiting = 0

    def _take(self, suspect: bool) -> bool | None:
        """Take a free slot a ``suspect`` or clean address may use: True for the reserved
        one, False for a shared one, None if there is none."""
        if not suspect and self._reserved > 0:
            self._reserved -= 1
            return True
        if self._free > 0:
            self._free -= 1
            return False
        return None

    def _may_go(self, key: str, suspect: bool) -> bool:
        clean, flagged = self._turns
        if suspect:
            return not clean and bool(flagged) and flagged[0] == key and self._free > 0
        return bool(clean) and clean[0] == key and (self._reserved > 0 or self._free > 0)

    def acquire(self, key: str, timeout_s: float, suspect: bool = False) -> bool | None:
        """Take a slot for ``key``: which (pass it to :meth:`release`), or None if none came
        within ``timeout_s``; ``suspect``: the address has failed logins on record.

        Raises:
            RateLimitError: this address (or everyone) already has too many waiting.
        """
        with self._cond:
            ahead = self._turns[0] if not suspect else self._turns[0] + self._turns[1]
            if not ahead:
                taken = self._take(suspect)
                if taken is not None:
                    return taken
            queue = self._queues.get(key)
            if queue is not None and len(queue) >= self.per_key_waiting:
                raise RateLimitError("too many logins at once from this address", 1.0)
            if self._waiting >= self.total_waiting:
                raise RateLimitError("the server is busy: too many logins are waiting", 1.0)
            me = object()
            if queue is None:
                queue = self._queues[key] = deque()
                self._class[key] = int(suspect)
                self._turns[int(suspect)].append(key)
            suspect = bool(self._class[key])
            queue.append(me)
            self._waiting += 1
            deadline = time.monotonic() + timeout_s
            try:
                while True:
                    if queue[0] is me and self._may_go(key, suspect):
                        return self._take(suspect)
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return None
                    self._cond.wait(left)
            finally:
                self._waiting -= 1
                turns = self._turns[self._class[key]]
                turn = turns[0] == key and queue[0] is me
                queue.remove(me)
                if turn:  # served (or gave up at the head): the address's turn is over
                    turns.popleft()
                    if queue:
                        turns.append(key)
                elif not queue:
                    turns.remove(key)
                if not queue:
                    del self._queues[key]
                    del self._class[key]
                self._cond.notify_all()

    def release(self, reserved: bool) -> None:
        with self._cond:
            if reserved:
                self._reserved += 1
            else:
                self._free += 1
            self._cond.notify_all()


class LoginGuard:
    """Concurrency, back-off and attack reports for password checks.

    Nobody can lock another person out: the back-off is per (user name, client address),
    so failures for a therapist's name from one machine hold back that machine's tries at
    her name, never her own login from her ward's PC. A looser per-address limit holds back
    an address that fails under many names. A name that fails often (from anywhere) is
    reported (:meth:`failed` and :meth:`refused` return a :class:`NameUnderAttack` at 10,
    100, 1000 … failed or refused tries; the server writes it to the audit log, and the
    admin screen lists :meth:`under_attack`) and never locked.

    Args:
        concurrent: argon2 checks at once, plus one kept for addresses with no failure on
            record (a flood never takes it).
        wait_s: how long a login waits for its turn at a slot before 429 (long: the waiting
            are few, at most ``per_address_waiting`` per address, and each is served in turn);
            ``suspect_wait_s`` for an address with failures on record.
        free_failures: failures of a (name, address) before its back-off starts.
        base_delay_s, max_delay_s: a (name, address)'s back-off after its free failures:
            base, doubling, capped.
        address_free_failures, address_max_delay_s: the same for a client address under any
            name, looser (a clinic's staff may share one address); loopback is exempt (it
            is the machine itself; behind a proxy the forwarded address counts).
        attack_failures: failures of one name, from any address, that make a report.
        per_address_waiting: logins of one address that may wait for a slot at once.
        forget_s: a key with no failure for this long starts afresh.
    """

    def __init__(
        self,
        concurrent: int = 1,
        wait_s: float = 10.0,
        suspect_wait_s: float = 1.0,
        free_failures: int = 5,
        base_delay_s: float = 1.0,
        max_delay_s: float = 300.0,
        address_free_failures: int = 30,
        address_max_delay_s: float = 60.0,
        attack_failures: int = 10,
        per_address_waiting: int = 6,
        forget_s: float = 900.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._slots = _FairSlots(concurrent, per_address_waiting, total_waiting=32)
        self._pool = ThreadPoolExecutor(
            max_workers=concurrent + 1, thread_name_prefix="argon2", initializer=_lower_priority
        )
        self.wait_s = wait_s
        self.suspect_wait_s = suspect_wait_s
        self.free_failures = free_failures
        self.base_delay_s = base_delay_s
        self.max_delay_s = max_delay_s
        self.address_free_failures = address_free_failures
        self.address_max_delay_s = address_max_delay_s
        self.attack_failures = attack_failures
        self.forget_s = forget_s
        self._clock = clock
        self._failures: dict[str, _Failures] = {}
        self._names: dict[str, NameUnderAttack] = {}
        self._lock = threading.Lock()

    def check_allowed(self, username: str, address: str) -> None:
        """Refuse before any work a (name, address) or an address still in its back-off.

        Raises:
            RateLimitError: with the seconds left.
        """
        now = self._clock()
        with self._lock:
            for key in self._keys(username, address):
                entry = self._failures.get(key)
                if entry is not None and entry.blocked_until > now:
                    raise RateLimitError(
                        "too many failed logins from this address: wait before trying again",
                        entry.blocked_until - now,
                    )

    def run(self, check: Callable[..., T], *args: Any, address: str = "") -> T:
        """Run one password check on the guard's own low-priority threads.

        argon2 takes every core it can for tens of ms; at nice 19 it yields them to the
        event loop (the e-stop) and to the loops, and at most ``concurrent`` run at once,
        shared fairly between client addresses.

        Raises:
            RateLimitError: no slot free within ``wait_s``, or this address has too many
                logins waiting already.
        """
        with self._lock:
            entry = self._failures.get(f"addr:{address}")
            suspect = entry is not None and entry.count > 0
        wait_s = self.suspect_wait_s if suspect else self.wait_s
        slot = self._slots.acquire(address, wait_s, suspect)
        if slot is None:
            raise RateLimitError(
                f"the server is busy checking other logins (waited {wait_s:g} s)", 1.0
            )
        try:
            return self._pool.submit(check, *args).result()
        finally:
            self._slots.release(slot)

    @staticmethod
    def _keys(username: str, address: str) -> list[str]:
        return [f"user:{username.lower()}@{address}", f"addr:{address}"]

    def failed(self, username: str, address: str) -> NameUnderAttack | None:
        """Count a wrong password; the name's report when this failure makes one."""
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
                if over > 0 and (by_name or not _is_loopback(address)):
                    entry.blocked_until = now + min(cap, self.base_delay_s * 2.0 ** (over - 1))
            return self._count_name(username, address, now)

    def refused(self, username: str, address: str) -> NameUnderAttack | None:
        """Count a try that :meth:`check_allowed` refused against the name's attack record
        (an attacker held back still attacks); the name's report when this makes one."""
        now = self._clock()
        with self._lock:
            return self._count_name(username, address, now)

    def _count_name(self, username: str, address: str, now: float) -> NameUnderAttack | None:
        name = username.lower()
        attack = self._names.get(name)
        if attack is None:
            attack = self._names[name] = NameUnderAttack(username, 0, [], now, now)
        attack.failures += 1
        attack.last = now
        if address not in attack.addresses and len(attack.addresses) < 20:
            attack.addresses.append(address)
        due = self.attack_failures
        while due <= attack.reported_at_failures:
            due *= 10
        if attack.failures < due:
            return None
        attack.reported_at_failures = attack.failures
        return NameUnderAttack(**{**attack.__dict__, "addresses": list(attack.addresses)})

    def succeeded(self, username: str, address: str) -> None:
        """A right password: that (name, address) starts afresh (the address and the
        name's attack record keep theirs)."""
        with self._lock:
            self._failures.pop(f"user:{username.lower()}@{address}", None)

    def under_attack(self) -> list[NameUnderAttack]:
        """Names with at least ``attack_failures`` failures not yet forgotten, most first."""
        now = self._clock()
        with self._lock:
            self._expire(now)
            found = [
                NameUnderAttack(**{**a.__dict__, "addresses": list(a.addresses)})
                for a in self._names.values()
                if a.failures >= self.attack_failures
            ]
        return sorted(found, key=lambda a: -a.failures)

    def _expire(self, now: float) -> None:
        for table in (self._failures, self._names):
            if len(table) < 10_000:
                stale = [k for k, e in table.items() if now - e.last > self.forget_s]
            else:  # a flood of fresh names or addresses: keep memory bounded
                stale = sorted(table, key=lambda k: table[k].last)[:5_000]
            for key in stale:
                del table[key]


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
