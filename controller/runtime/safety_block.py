"""The e-stop as shared memory the loop reads every tick, before it computes torque.

An e-stop must not wait for anything: not the command pipe (busy while the loop warms up),
not the server's thread pool, not the database. The parent (the server) creates one block per
loop process and hands it over at spawn; from then on it only *writes* the request words and
the loop only *writes* its acknowledgement, so no lock is needed (aligned 64-bit words).

Words:

* ``estop``: 1 while the e-stop is latched, 0 once a therapist has reset it;
* ``generation``: raised by every change of ``estop``, so the parent can tell which request
  an acknowledgement answers;
* ``ack_generation``, ``ack_tick``, ``ack_estop``: the last generation the loop acted on, the
  tick from which that took effect (zero torque from ``ack_tick`` for an e-stop) and the value
  of ``estop`` it acted on.

The e-stop is a *level*: the loop latches whenever it reads ``estop = 1``, whatever the
generation says, so a press is acted on even if the loop reads between the parent's two
stores. The order makes the acknowledgement honest: the parent writes ``estop`` before
``generation``, the loop reads ``generation`` before ``estop`` (stores and loads keep their
program order on x86-64, which the loop's host is), so a loop that acknowledges a generation
has read that generation's value or a newer one. Release is an edge: only a new generation
with ``estop = 0`` clears the latch, so the word never clears an e-stop latched another way.

* ``set_ns``, ``ack_ns``: ``CLOCK_MONOTONIC`` nanoseconds (the same clock in every process of
  the machine) when the request was written and when the loop acknowledged it, so the time
  from a press's arrival to the word and to the loop can be measured across processes.

A block created latched makes a loop that starts during an e-stop come up at zero torque.

The words live in an anonymous memory file (``memfd``) of their own, not in a process's heap:
the loop process gets it at spawn (pickled as a duplicated descriptor), and the e-stop
listener (:mod:`backend.estop_listener`, a process of its own) gets it over a Unix socket
(``SCM_RIGHTS``), so the listener, the server and the loop map the same 64 bytes. Nothing has
a name in the file system: a SIGKILLed server leaves nothing behind.
"""

from __future__ import annotations

import mmap
import os
import time
import weakref
from typing import Any

_ESTOP, _GENERATION, _ACK_GENERATION, _ACK_TICK, _ACK_ESTOP, _SET_NS, _ACK_NS = range(7)
WORDS = 8
SIZE_BYTES = 8 * WORDS


def _memfd() -> int:
    """An anonymous shared memory file of :data:`SIZE_BYTES` (a tmpfs file where memfd is
    missing)."""
    try:
        fd = os.memfd_create("exotutor-estop", os.MFD_CLOEXEC)
    except (AttributeError, OSError):
        import tempfile

        fd, path = tempfile.mkstemp(prefix="exotutor-estop-", dir="/dev/shm")
        os.unlink(path)
    os.ftruncate(fd, SIZE_BYTES)
    return fd


class SafetyBlock:
    """Parent-written e-stop request, loop-written acknowledgement (picklable at spawn).

    Args:
        ctx: the multiprocessing context the loop process is spawned with (unused: the words
            are a memory file of their own; kept so callers need not change).
        estop: create it latched.
        fd: map this memory file (one received from another process) instead of a new one;
            the block takes ownership of the descriptor.
    """

    def __init__(
        self, ctx: Any | None = None, *, estop: bool = False, fd: int | None = None
    ) -> None:
        fresh = fd is None
        self._fd = _memfd() if fd is None else fd
        self._closer = weakref.finalize(self, os.close, self._fd)
        self._map(self._fd)
        if fresh:
            self._words[_ACK_GENERATION] = -1
            self._words[_ACK_TICK] = -1
            self._words[_ACK_ESTOP] = -1
            if estop:
                self.set_estop(True)

    def _map(self, fd: int) -> None:
        self._mmap = mmap.mmap(fd, SIZE_BYTES)
        self._words = memoryview(self._mmap).cast("q")

    def fileno(self) -> int:
        """The memory file's descriptor (to send to the e-stop listener)."""
        return self._fd

    def __getstate__(self) -> dict[str, Any]:
        from multiprocessing.reduction import DupFd

        return {"fd": DupFd(self._fd)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._fd = state["fd"].detach()
        self._closer = weakref.finalize(self, os.close, self._fd)
        self._map(self._fd)

    # -- the parent's side ---------------------------------------------------------------------

    def set_estop(self, latched: bool) -> int:
        """Request (or release) the e-stop; the generation this request has.

        The word first, its generation second (see the module's docstring for why).
        """
        words = self._words
        if bool(words[_ESTOP]) == latched:
            return int(words[_GENERATION])
        self._write_estop(latched)
        return self._raise_generation()

    def _write_estop(self, latched: bool) -> None:
        self._words[_ESTOP] = 1 if latched else 0

    def _raise_generation(self) -> int:
        words = self._words
        words[_SET_NS] = time.monotonic_ns()
        words[_GENERATION] += 1
        return int(words[_GENERATION])

    def acknowledged_tick(self, generation: int) -> int | None:
        """The tick from which the loop acted on ``generation`` (None: not yet)."""
        words = self._words
        if int(words[_ACK_GENERATION]) >= generation:
            return int(words[_ACK_TICK])
        return None

    @property
    def acknowledged_estop(self) -> bool | None:
        """The value of ``estop`` the loop last acted on (None: it has acted on none)."""
        value = int(self._words[_ACK_ESTOP])
        return None if value < 0 else bool(value)

    @property
    def acknowledged_generation(self) -> int:
        """The last generation the loop acted on (-1: none)."""
        return int(self._words[_ACK_GENERATION])

    @property
    def set_ns(self) -> int:
        """``time.monotonic_ns()`` when the last request was written (0: never)."""
        return int(self._words[_SET_NS])

    @property
    def acknowledged_ns(self) -> int:
        """``time.monotonic_ns()`` when the loop last acknowledged (0: never)."""
        return int(self._words[_ACK_NS])

    # -- the loop's side -----------------------------------------------------------------------

    @property
    def estop(self) -> bool:
        return bool(self._words[_ESTOP])

    @property
    def generation(self) -> int:
        return int(self._words[_GENERATION])

    @property
    def pending(self) -> bool:
        """A change the loop has not acknowledged yet (one comparison per tick)."""
        words = self._words
        return bool(words[_GENERATION] != words[_ACK_GENERATION])

    def acknowledge(self, generation: int, tick: int, estop: bool) -> None:
        """Record what the loop acted on; the generation last, as the parent reads it first."""
        words = self._words
        words[_ACK_TICK] = tick
        words[_ACK_ESTOP] = 1 if estop else 0
        words[_ACK_NS] = time.monotonic_ns()
        words[_ACK_GENERATION] = generation

    def close(self) -> None:
        """Unmap and close the descriptor (idempotent; a process exiting does it too)."""
        words, self._words = self._words, None  # type: ignore[assignment]
        if words is None:
            return
        words.release()
        self._mmap.close()
        self._closer()


def acknowledgement(word: SafetyBlock, generation: int) -> dict[str, Any] | None:
    """What the loop acknowledged once it acted on ``generation`` or a newer one (the tick
    from which that took effect, the generation and the ``estop`` value it acted on, and
    ``at_ns``); None while it has not. The one reading of an acknowledgement, for the server
    and the e-stop listener alike."""
    tick = word.acknowledged_tick(generation)
    if tick is None:
        return None
    return {
        "tick": tick,
        "generation": word.acknowledged_generation,
        "estop": word.acknowledged_estop,
        "at_ns": word.acknowledged_ns,
    }
