"""The patient's impedance of each finished step, estimated in a worker process.

An estimate runs the augmented Kalman filter and the least squares over every sample of a
step (tens of milliseconds of Python). Done on the session's pump thread it held the
server's GIL that long, once a step: the event loop (the e-stop's reply, the telemetry
sockets) waited behind it, by seconds on a loaded machine (``python -m benchmarks --only
under_load``). Here one worker process per server, at a lower CPU priority and gone with its
server, does the sums; the pump only hands the step over and stores the answer when it
comes.

Where no worker can be had (it died, or the platform refuses), the estimate is made in the
calling thread, as before: a late estimate is better than none.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from controller.errors import ExotutorError
from controller.estimation.impedance_ls import StepImpedanceEstimate, estimate_step_impedance
from controller.model.dynamics import LegModel
from controller.model.exoskeleton import Exoskeleton
from controller.runtime.orphan import SPAWN
from controller.types import StepRecord

LOG = logging.getLogger(__name__)
WORKER_NICE = 10
"""The worker's CPU priority below the server's (an estimate can wait; a reply cannot)."""

Done = Callable[[StepImpedanceEstimate | None], None]
"""Called once with the estimate, or None where the step gave none (the reason is logged)."""

_pool: ProcessPoolExecutor | None = None
_guard = threading.Lock()


def _workers() -> ProcessPoolExecutor:
    global _pool
    with _guard:
        if _pool is None:
            _pool = ProcessPoolExecutor(
                1,
                mp_context=SPAWN,  # gone with the server, even while it starts (orphan.py)
                initializer=os.nice,
                initargs=(WORKER_NICE,),
            )
        return _pool


def shutdown_estimators() -> None:
    """End the worker (the server calls this when it stops)."""
    global _pool
    with _guard:
        pool, _pool = _pool, None
    if pool is not None:
        pool.shutdown(wait=False, cancel_futures=True)


def _estimate_here(
    record: StepRecord, model: LegModel, exoskeleton: Exoskeleton
) -> StepImpedanceEstimate | None:
    try:
        return estimate_step_impedance(record, model, exoskeleton)
    except ExotutorError as err:
        LOG.warning("step %s: no estimate: %s", record.index, err)
        return None


def _drop(pool: ProcessPoolExecutor) -> None:
    """Forget a broken pool (the next estimate starts a fresh worker), unless replaced."""
    global _pool
    with _guard:
        if _pool is pool:
            _pool = None
    pool.shutdown(wait=False, cancel_futures=True)


def estimate_step(
    record: StepRecord, model: LegModel, exoskeleton: Exoskeleton, done: Done
) -> Future[StepImpedanceEstimate | None] | None:
    """Estimate ``record``'s impedance off this process's GIL; ``done`` gets the answer.

    Returns:
        The worker's future (``done`` runs from the pool's thread when it completes), or None
        where the estimate was made here, ``done`` called already.
    """
    pool = _workers()
    try:
        future = pool.submit(_estimate_here, record, model, exoskeleton)
    except (BrokenProcessPool, RuntimeError, OSError) as err:
        LOG.warning(
            "step %s: the estimate worker is unavailable (%s): estimating here", record.index, err
        )
        _drop(pool)
        done(_estimate_here(record, model, exoskeleton))
        return None

    def finished(f: Future[StepImpedanceEstimate | None]) -> None:
        if f.cancelled():
            return
        try:
            result = f.result()
        except BrokenProcessPool as err:
            LOG.warning(
                "step %s: the estimate worker died (%s): estimating here", record.index, err
            )
            _drop(pool)
            result = _estimate_here(record, model, exoskeleton)
        done(result)

    future.add_done_callback(finished)
    return future
