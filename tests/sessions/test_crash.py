"""A recording process killed with SIGKILL: what it committed survives, the session is
marked ``interrupted`` at the next start, and a live or remote owner is left alone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

from controller.runtime.telemetry import frames_from_result
from sessions.db import Database, open_database
from sessions.models import utcnow
from sessions.repository import (
    create_patient,
    create_session,
    get_patient,
    get_session,
    list_sessions,
    mark_interrupted,
    step_metrics,
    transition,
)
from sessions.telemetry import read_telemetry

from .conftest import SIM_DAMPING, SIM_SEED, SIM_STEPS

RATE_HZ = 200
KILL_AFTER_FRAMES = 400  # 2 s of recording

CHILD = textwrap.dedent(
    f"""
    import sys, time
    from controller.control.base import FixedImpedance
    from controller.sim.simulator import Simulator
    from controller.system.setup import SimulationSetup
    from controller.runtime.telemetry import frames_from_result
    from sessions.db import open_database
    from sessions.recorder import Recorder
    from sessions.repository import create_patient, create_session, transition

    result = Simulator(SimulationSetup(seed={SIM_SEED}), FixedImpedance(40.0, {SIM_DAMPING})).run({SIM_STEPS})
    frames = list(frames_from_result(result))
    database = open_database(sys.argv[1])
    with database.transaction() as db:
        session = create_session(db, create_patient(db, "P-KILL"), controller_kind="fixed")
        transition(db, session.id, "running")
        sid = session.id
    recorder = Recorder(database, sid).start()
    print("session", sid, flush=True)
    t0 = time.monotonic()
    for i, frame in enumerate(frames):  # the 200 Hz loop, in real time
        delay = t0 + i / {RATE_HZ} - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        recorder.submit(frame)
        if (i + 1) % 20 == 0:
            print("submitted", i + 1, flush=True)
    time.sleep(60)  # killed before this ends
    """
)


def test_sigkill_mid_session_loses_at_most_about_a_second(
    db_url: str, tmp_path: Path, sim_runs
) -> None:
    script = tmp_path / "record.py"
    script.write_text(CHILD)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(
        [sys.executable, str(script), db_url],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    submitted = 0
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("submitted"):
                submitted = int(line.split()[1])
                if submitted >= KILL_AFTER_FRAMES:
                    os.kill(proc.pid, signal.SIGKILL)
                    break
    finally:
        proc.kill()
        _, stderr = proc.communicate(timeout=30)
    assert submitted >= KILL_AFTER_FRAMES, f"the child never got going: {stderr[-2000:]}"
    assert proc.returncode == -signal.SIGKILL

    database = open_database(db_url)  # the next start
    try:
        with database.session() as db:
            (session,) = list_sessions(db, get_patient(db, "P-KILL"))
            assert session.state == "interrupted" and "ended without closing" in session.end_reason
            assert session.ended_at is not None
            stored = read_telemetry(db, session.id)
            metric_steps = {m.step for m in step_metrics(db, session.id)}
            assert session.recorded_frames == len(stored)
    finally:
        database.close()
    print(
        f"\n[{db_url.split(':')[0]}] killed after {submitted} frames submitted; {len(stored)} stored"
    )
    # At most about a second lost (the recorder commits every 0.5 s and queues at most 0.5 s;
    # 1.2 s allows for a busy machine); the child may have submitted a few frames past its print.
    assert submitted - 1.2 * RATE_HZ <= len(stored) <= submitted + 20
    expected = np.stack([f.pack() for f in frames_from_result(sim_runs[40.0])])
    np.testing.assert_array_equal(stored.rows, expected[: len(stored)])
    # A step's metrics are committed with the first frame of the next step.
    assert metric_steps == set(range(int(stored.column("step")[-1])))


def test_live_and_recent_remote_owners_are_left_alone(database: Database) -> None:
    with database.transaction() as db:
        patient = create_patient(db, "P-OWN")
        ids = []
        for _ in range(4):
            s = create_session(db, patient, controller_kind="transparent")
            transition(db, s.id, "running")
            ids.append(s.id)
        mine, remote_fresh, remote_stale, paused_stale = (get_session(db, i) for i in ids)
        now = utcnow()
        remote_fresh.owner_host = remote_stale.owner_host = paused_stale.owner_host = "exo-pc-2"
        remote_fresh.heartbeat_at = now - timedelta(seconds=5)
        remote_stale.heartbeat_at = now - timedelta(seconds=120)
        paused_stale.heartbeat_at = now - timedelta(seconds=120)
        transition(db, paused_stale.id, "paused")
        paused_stale.owner_host, paused_stale.heartbeat_at = (
            "exo-pc-3",
            now - timedelta(seconds=120),
        )
    with database.transaction() as db:
        marked = mark_interrupted(db, stale_after_s=60.0)
    assert sorted(marked) == sorted([remote_stale.id, paused_stale.id])
    with database.session() as db:
        states = {i: get_session(db, i).state for i in ids}
    assert states == {
        mine.id: "running",  # this process is alive
        remote_fresh.id: "running",  # another PC, heartbeat 5 s ago
        remote_stale.id: "interrupted",
        paused_stale.id: "interrupted",
    }


@pytest.mark.parametrize("state", ["created", "completed"])
def test_sessions_not_running_are_never_interrupted(database: Database, state: str) -> None:
    with database.transaction() as db:
        s = create_session(db, create_patient(db, "P-X"), controller_kind="transparent")
        s.created_at = utcnow() - timedelta(days=30)
        if state == "completed":
            transition(db, s.id, "running")
            s.owner_host, s.owner_pid = "gone", 999_999
            transition(db, s.id, "completed")
    with database.transaction() as db:
        assert mark_interrupted(db, stale_after_s=1.0) == []
