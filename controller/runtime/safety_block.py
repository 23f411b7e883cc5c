"""The e-stop as shared memory the loop reads every tick, before it computes torque.

An e-stop must not wait for anything: not the command pipe (busy while the loop warms up),
not the server's thread pool, not the database. The parent (the server) creates one block per
loop process and hands it over at spawn; from then on it only *writes* the request word and
the loop only *writes* its acknowledgement, so no lock is needed (aligned 64-bit words).

Words:

* ``estop``: 1 while the e-stop is latched, 0 once a therapist has reset it;
* ``generation``: raised by every change of ``estop``, so the parent can tell which request
  an acknowledgement answers;
* ``ack_generation``, ``ack_tick``: the last generation the loop acted on, and the tick from
  which that took effect (zero torque from ``ack_tick`` for an e-stop).

A block created latched makes a loop that starts during an e-stop come up at zero torque.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any

import numpy as np

_ESTOP, _GENERATION, _ACK_GENERATION, _ACK_TICK = range(4)


class SafetyBlock:
    """Parent-written e-stop request, loop-written acknowledgement (picklable at spawn).

    Args:
        ctx: the multiprocessing context the loop process is spawned with.
        estop: create it latched.
    """

    def __init__(self, ctx: Any | None = None, *, estop: bool = False) -> None:
        ctx = ctx if ctx is not None else mp.get_context("spawn")
        self._raw = ctx.RawArray("q", 4)
        self._words = np.frombuffer(self._raw, dtype=np.int64)
        self._words[_ACK_GENERATION] = -1
        self._words[_ACK_TICK] = -1
        if estop:
            self.set_estop(True)

    def __getstate__(self) -> dict[str, Any]:
        return {"raw": self._raw}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._raw = state["raw"]
        self._words = np.frombuffer(self._raw, dtype=np.int64)

    # -- the parent's side ---------------------------------------------------------------------

    def set_estop(self, latched: bool) -> int:
        """Request (or release) the e-stop; the generation this request has."""
        words = self._words
        if bool(words[_ESTOP]) == latched:
            return int(words[_GENERATION])
        words[_GENERATION] += 1
        words[_ESTOP] = 1 if latched else 0
        return int(words[_GENERATION])

    def acknowledged_tick(self, generation: int) -> int | None:
        """The tick from which the loop acted on ``generation`` (None: not yet)."""
        words = self._words
        if int(words[_ACK_GENERATION]) >= generation:
            return int(words[_ACK_TICK])
        return None

    # -- the loop's side -----------------------------------------------------------------------

    @property
    def estop(self) -> bool:
        return bool(self._words[_ESTOP])

    @property
    def generation(self) -> int:
        return int(self._words[_GENERATION])

    @property
    def pending(self) -> bool:
        """A change the loop has not acted on yet (one comparison per tick)."""
        words = self._words
        return bool(words[_GENERATION] != words[_ACK_GENERATION])

    def acknowledge(self, generation: int, tick: int) -> None:
        words = self._words
        words[_ACK_TICK] = tick
        words[_ACK_GENERATION] = generation
