"""Background jobs of the API: what-if replays take seconds, so a request starts one and
gets its id (202), and the client polls ``GET /api/replays/{id}``.

The job table lives in the server process (a restart forgets it: a replay is cheap to ask
for again). The simulation runs in a worker process of its own (spawned, one at a time), so
a replay never shares the server's GIL with the WebSocket senders; the store is read in the
request (:func:`sessions.replay.plan_replay`) and only plain data crosses to the worker.
"""

from __future__ import annotations

import atexit
import threading
import uuid
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict

from backend.errors import ConflictError
from backend.schemas import ALPHA_RANGE, BETA_RANGE, OneOf, Range
from controller.control.base import CONTROLLER_KINDS
from controller.runtime.orphan import SPAWN

MAX_JOBS = 64
"""Finished jobs beyond this many are forgotten, oldest first."""
MAX_PENDING = 4
"""Unfinished jobs at once; a fifth is refused (409) rather than queued without bound."""

JobState = Literal["queued", "running", "done", "failed"]


class ReplayIn(BaseModel):
    """Weights and controller of a what-if replay (each default: as the session recorded)."""

    model_config = ConfigDict(extra="forbid")
    alpha: Annotated[float, Range(*ALPHA_RANGE, "1/rad²")] | None = None
    beta: Annotated[float, Range(*BETA_RANGE, "1/(N·m)²")] | None = None
    controller: Annotated[str, OneOf(tuple(CONTROLLER_KINDS))] | None = None


class JobOut(BaseModel):
    id: str
    kind: str
    state: JobState
    session_id: int
    created_at: datetime
    finished_at: datetime | None = None
    result: dict[str, Any] | None = None
    error: str | None = None


@dataclass
class Job:
    id: str
    kind: str
    session_id: int
    future: Future[dict[str, Any]]
    created_at: datetime = field(default_factory=lambda: datetime.now(UTC))
    finished_at: datetime | None = None

    def out(self) -> JobOut:
        f = self.future
        if not f.done():
            state: JobState = "running" if f.running() else "queued"
            return JobOut(
                id=self.id,
                kind=self.kind,
                state=state,
                session_id=self.session_id,
                created_at=self.created_at,
            )
        err = f.exception()
        return JobOut(
            id=self.id,
            kind=self.kind,
            state="failed" if err is not None else "done",
            session_id=self.session_id,
            created_at=self.created_at,
            finished_at=self.finished_at,
            result=None if err is not None else f.result(),
            error=None if err is None else f"{err.__class__.__name__}: {err}",
        )


class JobTable:
    """Jobs by id, run one at a time in a spawned worker process."""

    def __init__(self) -> None:
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # gone with the server, even while it starts (controller/runtime/orphan.py)
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=SPAWN)
        return self._pool

    def submit(self, kind: str, session_id: int, fn: Any, *args: Any) -> Job:
        """Queue ``fn(*args)`` (a module-level function: it runs in the worker process).

        Raises:
            ConflictError: already :data:`MAX_PENDING` jobs waiting or running.
        """
        with self._lock:
            pending = sum(1 for j in self._jobs.values() if not j.future.done())
            if pending >= MAX_PENDING:
                raise ConflictError(
                    f"{pending} {kind} jobs are waiting or running (at most {MAX_PENDING}): "
                    "poll them until they finish, then ask again"
                )
            try:
                future = self._executor().submit(fn, *args)
            except BrokenProcessPool:  # a worker died: start a new one
                self._pool = None
                future = self._executor().submit(fn, *args)
            job = Job(uuid.uuid4().hex, kind, session_id, future)
            future.add_done_callback(lambda _f: setattr(job, "finished_at", datetime.now(UTC)))
            self._jobs[job.id] = job
            self._forget_old()
            return job

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            return self._jobs.get(job_id)

    def _forget_old(self) -> None:
        done = [j for j in self._jobs.values() if j.future.done()]
        for job in done[: max(0, len(self._jobs) - MAX_JOBS)]:
            del self._jobs[job.id]

    def close(self) -> None:
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None


JOBS = JobTable()
atexit.register(JOBS.close)
