"""What-if replays of a recorded session, run as jobs (:mod:`backend.jobs`): start one, poll it."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Response

from backend.deps import ReadDB, Researcher, Scoped, VisibleSession
from backend.jobs import JOBS, JobOut, ReplayIn
from backend.scope import session_site
from sessions.errors import NotFoundError

router = APIRouter(prefix="/api", tags=["research"])


@router.post("/sessions/{session_id}/replay", response_model=JobOut, status_code=202)
def start_replay(
    session_id: VisibleSession, body: ReplayIn, _: Researcher, db: ReadDB, response: Response
) -> JobOut:
    """Re-simulate a recorded session (its patient's impedance step by step) under other
    weights or another controller. Answers at once with a job; poll ``GET /api/replays/{id}``
    until ``state`` is ``done`` (``result``: predicted metrics beside the recorded ones, as
    ``exotutor replay --json``) or ``failed``."""
    from sessions.replay import plan_replay, run_replay

    plan = plan_replay(db, session_id, alpha=body.alpha, beta=body.beta, controller=body.controller)
    job = JOBS.submit("replay", session_id, run_replay, plan)
    response.headers["Location"] = f"/api/replays/{job.id}"
    return job.out()


@router.get("/replays/{job_id}", response_model=JobOut)
def read_replay(
    job_id: Annotated[str, Path(min_length=1, max_length=64, description="A replay job's id")],
    _: Researcher,
    scope: Scoped,
    db: ReadDB,
) -> JobOut:
    """A replay job: ``queued``, ``running``, ``done`` (with ``result``) or ``failed``."""
    job = JOBS.get(job_id)
    site = None if job is None else session_site(db, job.session_id)
    if job is None or site is None or not scope.sees(site):
        raise NotFoundError(f"replay job {job_id!r} does not exist (or was forgotten)")
    return job.out()
