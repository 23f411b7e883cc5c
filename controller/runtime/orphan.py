"""Spawned processes that do not outlive their parent, not even while they are starting up.

A ``spawn`` child spends its first seconds in ``multiprocessing``'s bootstrap: it imports the
parent's main module, then unpickles its target and arguments, importing NumPy, numba or
SQLAlchemy on the way. Until its target runs, nothing of ours watches the parent. And a
``ProcessPoolExecutor`` worker never notices its parent's death by itself: it waits on its call
queue, whose write end it holds too, so it blocks there forever (PPID 1, reading a pipe, no
CPU): the child left behind after a test-suite run. ``PR_SET_PDEATHSIG`` is no answer: it fires
when the *thread* that spawned the child ends, and our children are spawned from short-lived
threads (the next standby loop, a request's report worker).

:data:`SPAWN` is a ``spawn`` context whose processes carry their target through
:class:`_Guarded`: unpickling it in the child (before the target's module is imported) starts a
thread that ends the process as soon as its parent is gone, for the child's whole life (pool
workers). A process made with ``watch_until_started=True`` (a loop process) stops the watch when
its target starts: from then on its own parent-death handling (the command pipe's end: stop the
plant, then exit) must not be cut short.
"""

from __future__ import annotations

import importlib
import os
import threading
from collections.abc import Callable
from multiprocessing.context import SpawnContext, SpawnProcess
from typing import Any

WATCH_PERIOD_S = 0.1
"""How often a child looks at its parent (its PPID changes when the parent dies)."""

ORPHAN_EXIT_CODE = 3
"""The exit status of a child that found its parent gone."""


class _Watch:
    """The thread that ends a child whose parent is gone."""

    def __init__(self, parent_pid: int) -> None:
        self.parent_pid = parent_pid
        self.stopped = threading.Event()
        if os.getppid() != parent_pid:  # gone before the watch began
            os._exit(ORPHAN_EXIT_CODE)
        threading.Thread(target=self._run, name="parent-watch", daemon=True).start()

    def _run(self) -> None:
        while not self.stopped.wait(WATCH_PERIOD_S):
            if os.getppid() != self.parent_pid:
                os._exit(ORPHAN_EXIT_CODE)


class _Started:
    """The child's target, as unpickled: calling it stops the watch (``watch_until_started``)."""

    def __init__(self, watch: _Watch, target: Callable[..., Any]) -> None:
        self.watch, self.target = watch, target

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.watch.stopped.set()
        return self.target(*args, **kwargs)


def _watched(
    parent_pid: int, module: str, qualname: str, until_started: bool
) -> Callable[..., Any]:
    """In the child, while its process object is unpickled: watch the parent, then import the
    target's module (the heavy part of the start)."""
    watch = _Watch(parent_pid)
    target: Any = importlib.import_module(module)
    for name in qualname.split("."):
        target = getattr(target, name)
    return _Started(watch, target) if until_started else target


class _Guarded:
    """A target that, pickled for a child, starts the child's parent watch first."""

    def __init__(self, target: Callable[..., Any], until_started: bool) -> None:
        self.target, self.until_started = target, until_started

    def __reduce__(self) -> tuple[Any, ...]:
        t = self.target
        return (_watched, (os.getpid(), t.__module__, t.__qualname__, self.until_started))

    def __call__(self, *args: Any, **kwargs: Any) -> Any:  # run in this process (never spawned)
        return self.target(*args, **kwargs)


class GuardedProcess(SpawnProcess):
    """A ``spawn`` process whose start-up ends when its parent does (see the module)."""

    def __init__(
        self,
        *,
        target: Callable[..., Any] | None = None,
        watch_until_started: bool = False,
        **kwargs: Any,
    ) -> None:
        """As ``multiprocessing.Process``, with keyword arguments only."""
        guarded = _Guarded(target, watch_until_started) if target else None
        super().__init__(target=guarded, **kwargs)


class GuardedSpawnContext(SpawnContext):
    """``multiprocessing.get_context("spawn")`` with :class:`GuardedProcess` (also for a
    ``ProcessPoolExecutor``'s ``mp_context``)."""

    Process = GuardedProcess


SPAWN = GuardedSpawnContext()
"""The context every spawned child of ours is made with."""
