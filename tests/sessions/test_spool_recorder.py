"""The recorder commits from the loop's spool: the store's rows are the spool's, a store fault
loses nothing (reported, retried, memory bounded), and a restart imports the tail."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import event, select, update

from controller.runtime.spool import SpoolWriter, spool_path
from controller.runtime.telemetry import TelemetryFrame, frames_from_result
from sessions.db import Database, make_engine, open_database
from sessions.models import SafetyEvent, TherapySession
from sessions.progress import step_series
from sessions.recorder import Recorder
from sessions.repository import create_patient, create_session, get_session, transition
from sessions.spool_import import import_spools, store_key
from sessions.telemetry import append_rows, read_telemetry
from tests.sessions.test_recorder import RATE_HZ, _WriteLock

CHUNK = 100


def _running_session(database: Database, code: str) -> int:
    with database.transaction() as db:
        sid = create_session(db, create_patient(db, code), controller_kind="fixed").id
        transition(db, sid, "running")
        return sid


def _frames(sim_runs: dict, total: int) -> list[TelemetryFrame]:
    result = sim_runs[40.0]
    base = list(frames_from_result(result))
    ticks = result.q_rad.shape[1]
    return [
        dataclasses.replace(base[i % len(base)], t_s=i / RATE_HZ, step=i // ticks)
        for i in range(total)
    ]


def _short_waits(url: str) -> Database:
    """The same store, with lock waits of 0.1 s: a held lock is a failed commit at once (a real
    fault of the real database, not a stand-in)."""
    if url.startswith("sqlite"):
        engine = make_engine(url)

        @event.listens_for(engine, "connect")
        def _short(dbapi_connection: object, _record: object) -> None:
            cursor = dbapi_connection.cursor()  # type: ignore[attr-defined]
            cursor.execute("PRAGMA busy_timeout=100")
            cursor.close()

    else:
        engine = make_engine(url, connect_args={"options": "-c lock_timeout=100"})
    return Database.from_engine(engine)


def test_the_stored_rows_are_the_spool_rows(database: Database, sim_runs, tmp_path: Path) -> None:
    frames = _frames(sim_runs, 1500)
    sid = _running_session(database, "P-SP1")
    path = spool_path(tmp_path, sid)
    writer = SpoolWriter(path, sid, sync_interval_s=0)
    rec = Recorder(database, sid, spool=path, flush_interval_s=0.05).start()
    assert rec.spooled and not rec.submit(frames[0])  # frames come from the spool only
    for i, frame in enumerate(frames):
        writer.append(frame)
        if i % 100 == 0:
            time.sleep(0.005)  # the loop runs on while the recorder reads
    writer.close()
    stats = rec.close()
    assert stats.recorded == stats.submitted == len(frames) and stats.dropped == 0
    assert not path.exists() and rec.spool_deleted  # every row stored, the session ended
    with database.session() as db:
        stored = read_telemetry(db, sid)
        session = get_session(db, sid)
        series = step_series(db, sid)
    np.testing.assert_array_equal(stored.rows, np.stack([f.pack() for f in frames]))
    assert session.recorded_frames == len(frames) and session.dropped_frames == 0
    assert list(series["knee"].step) == list(range(int(frames[-1].step) + 1))


def test_a_store_fault_loses_no_frame_and_is_reported(
    database: Database, db_url: str, sim_runs, tmp_path: Path
) -> None:
    frames = _frames(sim_runs, 3000)
    sid = _running_session(database, "P-SP2")
    store = _short_waits(db_url)
    path = spool_path(tmp_path, sid)
    writer = SpoolWriter(path, sid, sync_interval_s=0)
    rec = Recorder(
        store,
        sid,
        spool=path,
        flush_interval_s=0.05,
        max_chunk_frames=CHUNK,
        backlog_chunks=3,
        max_backoff_s=0.2,
    ).start()
    for frame in frames[:1000]:
        writer.append(frame)
    assert rec.flush()
    lock = _WriteLock(db_url)  # another client holds the lock the recorder needs
    lock.thread.start()
    assert lock.acquired.wait(10)
    held: list[int] = []
    for i, frame in enumerate(frames[1000:2000]):
        writer.append(frame)  # the loop spools on
        if i % 50 == 0:
            held.append(rec.stats.in_memory)
            time.sleep(0.02)
    deadline = time.monotonic() + 10.0
    while store.health.available and time.monotonic() < deadline:
        time.sleep(0.01)
    during = store.health.status()
    backlog = rec.stats.backlog
    lock.release.set()
    lock.thread.join(10)
    for frame in frames[2000:]:
        writer.append(frame)
    writer.close()
    stats = rec.close()
    assert not during.available and during.since_wall_s is not None and during.reason
    assert backlog > 0  # frames waited in the spool while the store was down
    assert max(held) <= 3 * CHUNK  # and memory stayed bounded meanwhile
    assert store.health.available  # the store is back: the first good commit said so
    assert stats.failed_commits >= 1 and stats.dropped == 0
    assert stats.recorded == len(frames) and stats.backlog == 0 and not path.exists()
    with store.session() as db:
        stored = read_telemetry(db, sid)
        assert get_session(db, sid).dropped_frames == 0
    np.testing.assert_array_equal(stored.rows, np.stack([f.pack() for f in frames]))
    store.close()


def test_frames_the_spool_could_not_take_become_a_drop_event(
    database: Database, sim_runs, tmp_path: Path
) -> None:
    """A loop whose spool hits a full disk (a real tiny tmpfs): the frames it could not write
    are the only drops, counted with their span and logged as such."""
    from tests.runtime.test_spool import small_tmpfs

    frames = _frames(sim_runs, 1000)
    sid = _running_session(database, "P-SP3")
    with small_tmpfs(tmp_path, 64) as disk:
        path = spool_path(disk, sid)
        writer = SpoolWriter(path, sid, sync_interval_s=0)
        rec = Recorder(database, sid, spool=path, flush_interval_s=0.05).start()
        accepted = [writer.append(frame) for frame in frames]
        writer.close()
        stats = rec.close()
    written = sum(accepted)
    assert 0 < written < len(frames)
    assert stats.recorded == written and stats.dropped == len(frames) - written
    with database.session() as db:
        session = get_session(db, sid)
        (gap,) = db.scalars(
            select(SafetyEvent).where(
                SafetyEvent.session_id == sid, SafetyEvent.kind == "telemetry_dropped"
            )
        ).all()
    assert session.dropped_frames == stats.dropped and int(gap.value) == stats.dropped
    assert gap.t_s == pytest.approx(frames[written].t_s) and "spool" in gap.message


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_restart_imports_the_tail_and_marks_the_span(
    database: Database, db_url: str, sim_runs, tmp_path: Path
) -> None:
    frames = _frames(sim_runs, 2000)
    rows = np.stack([f.pack() for f in frames])
    committed = 1234  # what the dead server's recorder had stored (mid-step)
    sid = _running_session(database, "P-SP4")
    alive = _running_session(database, "P-SP5")
    spools = tmp_path / "spool"
    for session_id in (sid, alive):
        with SpoolWriter(
            spool_path(spools, session_id),
            session_id,
            meta={"store": store_key(database)},
            sync_interval_s=0,
        ) as writer:
            for frame in frames:
                writer.append(frame)
    with SpoolWriter(spool_path(spools, 999), 999, meta={"store": "elsewhere"}) as other:
        other.append(frames[0])
    with database.transaction() as db:
        append_rows(db, sid, rows[:committed])
        db.execute(
            update(TherapySession)
            .where(TherapySession.id.in_([sid, alive]))
            .values(recorded_frames=committed, owner_host=os.uname().nodename)
        )
        db.execute(
            update(TherapySession).where(TherapySession.id == sid).values(owner_pid=_dead_pid())
        )
        db.execute(
            update(TherapySession).where(TherapySession.id == alive).values(owner_pid=os.getpid())
        )
    import_spools(database, spools)  # what open_database(spool_dir=...) runs first
    reopened = open_database(db_url, spool_dir=spools)  # a second start finds nothing new
    with reopened.session() as db:
        session = get_session(db, sid)
        stored = read_telemetry(db, sid)
        series = step_series(db, sid)
        still = get_session(db, alive)
    reopened.close()
    np.testing.assert_array_equal(stored.rows, rows)  # to the frame
    assert session.state == "interrupted" and session.recorded_frames == len(frames)
    assert f"ticks 0-{len(frames) - 1}" in session.end_reason
    assert f"{len(frames) - committed} frames were imported" in session.end_reason
    # metrics of every step from the one the last commit was in (the recorder had stored the
    # earlier ones; this test's commit stored frames only)
    first = int(frames[committed - 1].step)
    assert list(series["knee"].step) == list(range(first, int(frames[-1].step) + 1))
    assert not spool_path(spools, sid).exists()
    assert still.state == "running" and spool_path(spools, alive).exists()  # a live owner's
    assert spool_path(spools, 999).exists()  # another store's spool is not ours to import


def test_spool_reads_never_block_the_writer(tmp_path: Path, sim_runs) -> None:
    """The loop's appends while a reader polls the header and reads rows as the recorder does
    (gross bound only: the timing goals are the benchmarks')."""
    frames = _frames(sim_runs, 2000)
    path = tmp_path / "session-1.spool"
    writer = SpoolWriter(path, 1, sync_interval_s=0.01)
    from controller.runtime.spool import SpoolReader

    stop = threading.Event()

    def read() -> None:
        with SpoolReader(path) as reader:
            seen = 0
            while not stop.is_set():
                header = reader.header()
                reader.read(seen, header.rows)
                seen = header.rows

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    latency = np.zeros(len(frames))
    for i, frame in enumerate(frames):
        start = time.perf_counter()
        writer.append(frame)
        latency[i] = time.perf_counter() - start
    stop.set()
    thread.join(5)
    writer.close()
    assert np.median(latency) < 0.005
