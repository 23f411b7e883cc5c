"""What a real-time process asks of an ordinary Linux PC: a CPU of its own, memory that never
faults, and a lower priority for the threads that do not tick.

* :func:`pin_to_cpu` — keep the calling thread (and the threads it starts later) on one CPU,
  and say so in :data:`LOOP_CPU_ENV`, so a drive emulator spawned by the loop process moves to
  the other CPUs (:func:`leave_loop_cpu`): the loop's wake-up never waits behind the drive's
  reply, and the CPU's caches hold the loop's own working set.
* :func:`lock_memory` — ``mlockall(MCL_CURRENT)`` where the system allows it (root,
  CAP_IPC_LOCK or an unlimited ``RLIMIT_MEMLOCK``), with glibc told to keep freed memory
  instead of handing it back (a page handed back is a page fault at the next allocation).
  ``MCL_FUTURE`` is not asked for: locking every later allocation, thread stacks included,
  stalled a loop for seconds on the test machine.
* :func:`lower_this_thread` — a helper thread of the loop process (the step planner) at
  SCHED_FIFO 1: below the loop and the emulator, above the rest of the machine, so it never
  holds the GIL while descheduled (see there).

Each returns False (and logs why) where the system refuses; none is needed for correctness.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import resource

LOG = logging.getLogger(__name__)

LOOP_CPU_ENV = "EXOTUTOR_LOOP_CPU"
"""Set by :func:`pin_to_cpu` in the loop process; read by the processes it spawns."""
_MCL_CURRENT, _MCL_FUTURE = 1, 2
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4


def default_loop_cpu() -> int | None:
    """The CPU a lone loop is pinned to where there are several: the last one (the first
    takes most interrupts); None on a single CPU."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    return cpus[-1] if len(cpus) >= 2 else None


def pin_to_cpu(cpu: int) -> bool:
    """Keep the calling thread, and the threads and processes it starts later, on ``cpu``."""
    try:
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError, ValueError) as err:
        LOG.warning("pinning to CPU %d not available: %s", cpu, err)
        return False
    os.environ[LOOP_CPU_ENV] = str(cpu)
    return True


def leave_loop_cpu() -> bool:
    """In a process the loop process spawned (the drive emulator): run on every CPU but the
    loop's, where there is another. False where there was nothing to do."""
    value = os.environ.get(LOOP_CPU_ENV)
    if value is None:
        return False
    with contextlib.suppress(AttributeError, OSError, ValueError):
        online = set(range(os.cpu_count() or 1))
        others = online - {int(value)}
        if others:
            os.sched_setaffinity(0, others)
            return True
    return False


def lock_memory() -> bool:
    """Lock the process's memory as it is now (see the module); False where refused."""
    try:
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        if soft != resource.RLIM_INFINITY and os.geteuid() != 0:
            LOG.info("memory not locked: RLIMIT_MEMLOCK is %d bytes", soft)
            return False
        libc = ctypes.CDLL(None, use_errno=True)
        libc.mallopt(_M_TRIM_THRESHOLD, 1 << 30)  # keep freed heap
        libc.mallopt(_M_MMAP_MAX, 0)  # large blocks from the (locked) heap, not fresh mmaps
        if libc.mlockall(_MCL_CURRENT) != 0:
            LOG.warning("mlockall refused: %s", os.strerror(ctypes.get_errno()))
            return False
    except (AttributeError, OSError) as err:
        LOG.warning("memory not locked: %s", err)
        return False
    return True


PLANNER_RT_PRIORITY = 1
"""SCHED_FIFO priority of a helper thread of a SCHED_FIFO loop process: below the loop (50) and
the drive emulator (40), above every process under the normal scheduler."""


def lower_this_thread() -> bool:
    """The calling helper thread (the step planner) below the loop thread, yet never
    descheduled by the rest of the machine while it holds the GIL.

    The threads of a SCHED_FIFO process inherit its priority: a CPU-bound one there is never
    preempted by the loop. Under the normal scheduler at a raised nice value, though, it was
    worse: holding the GIL, it lost its CPU to the machine's other processes, and the loop
    thread waited for the GIL until it got it back (100-250 ms stalls at load 10 on 2 cores,
    a priority inversion). At SCHED_FIFO 1 the loop (and the emulator) preempt it, nothing
    else does, so when the loop asks for the GIL it gets it within the switch interval. A loop
    under the normal scheduler leaves its helper threads as they are (the same policy).
    Returns True when the priority was changed.
    """
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return False
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PLANNER_RT_PRIORITY))
    except (AttributeError, OSError) as err:
        LOG.debug("thread priority unchanged: %s", err)
        return False
    return True
