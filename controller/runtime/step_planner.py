"""A controller's between-steps work, off the real-time tick.

The per-step optimum fits the patient to the step just ended and optimises the next step's
impedance (seed 002 section 4.4): 11-16 ms of SLSQP and least squares. Done in the tick that
ends the step, it overran two or three 5 ms deadlines at every heel strike (18 misses in a
session's first 2000 ticks). A controller that offers the two halves of ``end_step``:

* ``plan_step(record) -> plan``: the heavy half; reads, never changes, what ``step`` uses,
* ``apply_step_plan(plan)``: the light half, which puts the plan in force,

has the first run here, on a thread of the loop process below the loop's priority
(:func:`~controller.runtime.realtime.lower_this_thread`), and the
second at the first tick boundary after it is ready (a few ticks into the next swing phase,
instead of at its first tick). Offline runs (the simulator, a loop on a simulated clock) keep
calling ``end_step`` at the step's end, so their results do not depend on the machine.
"""

from __future__ import annotations

import logging
import queue
import threading
from typing import Any

from controller.runtime.realtime import lower_this_thread
from controller.types import StepRecord

LOG = logging.getLogger(__name__)


def plans_steps(controller: Any) -> bool:
    """Whether ``controller`` splits its ``end_step`` (see the module)."""
    return callable(getattr(controller, "plan_step", None)) and callable(
        getattr(controller, "apply_step_plan", None)
    )


class StepPlanner:
    """One thread that plans each finished step in turn for the controller that ended it.

    A plan is made only after the previous one was applied, so each plan starts from the
    state the previous one left. A plan for a controller that has been replaced meanwhile (a
    live change of kind) is dropped.
    """

    def __init__(self) -> None:
        self._records: queue.Queue[tuple[Any, StepRecord] | None] = queue.Queue()
        self._ready: tuple[Any, Any] | None = None
        self._applied = threading.Event()
        self._applied.set()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="step-planner", daemon=True)
        self._thread.start()

    def submit(self, controller: Any, record: StepRecord) -> None:
        """Plan the step after ``record`` for ``controller`` (returns at once)."""
        self._records.put((controller, record))

    def apply_ready(self, controller: Any) -> bool:
        """At a tick boundary: put a finished plan in force. True if one was applied."""
        with self._lock:
            ready, self._ready = self._ready, None
        if ready is None:
            return False
        planned_for, plan = ready
        try:
            if planned_for is controller:
                controller.apply_step_plan(plan)
                return True
            return False
        finally:
            self._applied.set()

    def close(self) -> None:
        self._records.put(None)
        self._applied.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        # Below the tick, above the machine: never descheduled while it holds the GIL.
        lower_this_thread()
        while True:
            item = self._records.get()
            if item is None:
                return
            self._applied.wait()
            controller, record = item
            try:
                plan = controller.plan_step(record)
            except Exception:
                LOG.exception(
                    "controller %s failed to plan after step %s", controller.kind, record.index
                )
                continue
            self._applied.clear()
            with self._lock:
                self._ready = (controller, plan)
