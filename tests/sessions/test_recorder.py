"""The recorder: every frame stored as submitted, metrics per step, and under load a loop
that never blocks while a slowed writer's drops are counted."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
from sqlalchemy import delete, select, text

from controller.runtime.telemetry import TelemetryFrame, frames_from_result
from controller.sim.metrics import rms_per_step
from sessions.db import Database, make_engine
from sessions.errors import RecorderError, SessionClosedError, StoreConfigError
from sessions.models import SafetyEvent, TherapySession
from sessions.progress import step_series
from sessions.recorder import Recorder
from sessions.repository import create_patient, create_session, get_session, transition
from sessions.telemetry import read_telemetry

RATE_HZ = 200


def _running_session(database: Database, code: str = "P-REC") -> int:
    with database.transaction() as db:
        sid = create_session(db, create_patient(db, code), controller_kind="fixed").id
        transition(db, sid, "running")
        return sid


def test_every_frame_is_stored_bit_exact_with_per_step_metrics(
    database: Database, sim_runs
) -> None:
    result = sim_runs[40.0]
    frames = list(frames_from_result(result))
    ticks = result.q_rad.shape[1]
    sid = _running_session(database)
    k_est = np.array([[100.0, 60.0], [90.0, 50.0], [40.0, 20.0]])
    with Recorder(database, sid, capacity_frames=len(frames)) as rec:
        for i, frame in enumerate(frames):
            assert rec.submit(frame)
            if i == 5 * ticks + 10:  # during step 5: attached when the step ends
                rec.submit_patient_estimate(5, k_est, k_est / 20.0)
            if i == 3 * ticks + 4:  # step 2 is over and may be stored already: an update
                rec.submit_patient_estimate(2, 2 * k_est)
        rec.submit_safety_event(
            "torque_limit", frames[-1].t_s, joint="knee", value=61.0, limit=60.0
        )
    assert rec.stats.submitted == rec.stats.recorded == len(frames) and rec.stats.dropped == 0
    with database.session() as db:
        stored = read_telemetry(db, sid)
        np.testing.assert_array_equal(stored.rows, np.stack([f.pack() for f in frames]))
        session = get_session(db, sid)
        assert session.recorded_frames == len(frames) and session.dropped_frames == 0
        assert session.heartbeat_at is not None
        assert [(e.kind, e.joint, e.limit) for e in session.safety_events] == [
            ("torque_limit", "knee", 60.0)
        ]
        series = step_series(db, sid)
    # Oracle: the core's per-step RMS of the measured signals the frames carry.
    e_rms = np.rad2deg(rms_per_step(result.q_desired_rad[None] - result.q_measured_rad))
    tau_r = rms_per_step(result.tau_robot_nm)
    for i, joint in enumerate(("hip", "knee", "ankle")):
        s = series[joint]
        assert list(s.step) == list(range(result.steps))
        np.testing.assert_allclose(s.e_rms_deg, e_rms[:, i], rtol=1e-5)
        np.testing.assert_allclose(s.tau_robot_rms_nm, tau_r[:, i], rtol=1e-5, atol=1e-6)
        assert np.all(np.isnan(s.tau_user_rms_nm))  # no estimator ran: NULL, not zero
        np.testing.assert_allclose(s.patient_stiffness_nm_per_rad[5], k_est[i])
        np.testing.assert_allclose(s.patient_damping_nms_per_rad[5], k_est[i] / 20.0)
        np.testing.assert_allclose(s.patient_stiffness_nm_per_rad[2], 2 * k_est[i])
        assert np.all(np.isnan(s.patient_stiffness_nm_per_rad[[0, 1, 3, 4, 6, 7]]))
    np.testing.assert_allclose(series["knee"].robot_stiffness_nm_per_rad, 40.0)


class _WriteLock:
    """Another client holding the write lock the recorder needs: a deliberately slow writer.

    SQLite: an IMMEDIATE transaction of a second connection; PostgreSQL: an EXCLUSIVE lock on
    the telemetry table. The recorder's commit waits until it is released.
    """

    def __init__(self, url: str) -> None:
        self.engine = make_engine(url)
        self.acquired = threading.Event()
        self.release = threading.Event()
        self.thread = threading.Thread(target=self._hold, daemon=True)

    def _hold(self) -> None:
        if self.engine.dialect.name == "sqlite":
            raw = self.engine.raw_connection()  # the driver's own connection, in autocommit
            raw.driver_connection.execute("BEGIN IMMEDIATE")
            self.acquired.set()
            self.release.wait(30)
            raw.driver_connection.execute("ROLLBACK")
            raw.close()
        else:
            with self.engine.connect() as conn:
                conn.execute(text("LOCK TABLE telemetry_chunks IN EXCLUSIVE MODE"))
                self.acquired.set()
                self.release.wait(30)
                conn.rollback()
        self.engine.dispose()


def test_packed_rows_are_stored_as_frames_are(database: Database, sim_runs) -> None:
    """The server's pump hands over shared-memory rows: the same store, the same metrics."""
    frames = list(frames_from_result(sim_runs[40.0]))[:500]
    rows = np.stack([f.pack() for f in frames])
    by_frame, by_row = _running_session(database, "P-F"), _running_session(database, "P-R")
    with Recorder(database, by_frame, capacity_frames=len(frames)) as rec:
        for frame in frames:
            assert rec.submit(frame)
    with Recorder(database, by_row, capacity_frames=len(frames)) as rec:
        for row in rows:
            assert rec.submit_packed(row)
    with database.session() as db:
        np.testing.assert_array_equal(read_telemetry(db, by_row).rows, rows)
        a, b = step_series(db, by_frame), step_series(db, by_row)
        np.testing.assert_array_equal(a["knee"].e_rms_deg, b["knee"].e_rms_deg)


def test_slow_writer_drops_are_counted_and_the_loop_never_blocks(
    database: Database, db_url: str, sim_runs
) -> None:
    """60 s of 200 Hz frames on a 20x virtual clock; the writer is blocked for 15 s of it."""
    speedup = 20.0
    total = 60 * RATE_HZ
    lock_from, lock_to = 20 * RATE_HZ, 35 * RATE_HZ  # frame indices: 15 s without a writer
    base = list(frames_from_result(sim_runs[40.0]))
    ticks = sim_runs[40.0].q_rad.shape[1]
    frames = [
        dataclasses.replace(base[i % len(base)], t_s=i / RATE_HZ, step=i // ticks)
        for i in range(total)
    ]
    sid = _running_session(database)
    t0 = time.perf_counter()

    # 2 s of queue (100 ms of wall time at 20x) so that a busy machine's hiccup is not a drop.
    def clock() -> float:  # the loop's virtual time, s
        return (time.perf_counter() - t0) * speedup

    rec = Recorder(database, sid, capacity_frames=2 * RATE_HZ, clock=clock).start()
    lock = _WriteLock(db_url)
    latency_s = np.zeros(total)
    t0 = time.perf_counter()
    for i, frame in enumerate(frames):
        if i == lock_from:
            lock.thread.start()
            assert lock.acquired.wait(10)
            t0 += time.perf_counter() - (t0 + i / (RATE_HZ * speedup))  # schedule from now
        if i == lock_to:
            lock.release.set()
        ahead = t0 + i / (RATE_HZ * speedup) - time.perf_counter()
        if ahead > 0.002:
            time.sleep(ahead)
        start = time.perf_counter()
        rec.submit(frame)
        latency_s[i] = time.perf_counter() - start
    stats = rec.close()
    lock.thread.join(10)
    locked = lock_to - lock_from
    assert stats.submitted == total and stats.recorded + stats.dropped == total
    # The writer was blocked for `locked` frames: all but what the queue and one chunk held
    # were dropped; outside the lock the writer kept up (95 %: the machine is shared).
    assert stats.dropped >= locked - rec.capacity_frames - rec.max_chunk_frames
    assert stats.dropped <= locked + 0.05 * (total - locked)
    # The loop's side: appending to the queue, never waiting on the writer or the database.
    # The lock is released by this very loop (at lock_to), so a submit that waited for the
    # writer would stall until the lock's 30 s timeout: the locked span must take a small
    # fraction of that. Single latencies are not asserted: on a shared machine the OS may
    # pre-empt any call for tens of ms; speed is the benchmarks' business.
    assert latency_s[lock_from:lock_to].sum() < 3.0
    assert np.median(latency_s) < 0.02  # a queue append, not a database write (gross bound)
    with database.session() as db:
        session = get_session(db, sid)
        stored = read_telemetry(db, sid)
    assert session.recorded_frames == len(stored) == stats.recorded
    assert session.dropped_frames == stats.dropped
    index = np.rint(stored.column("t_s").astype(np.float64) * RATE_HZ).astype(int)
    assert np.all(np.diff(index) > 0)  # in order, no duplicates
    np.testing.assert_array_equal(stored.rows, np.stack([frames[i].pack() for i in index]))
    before = index[index < lock_from]
    assert before.size >= 0.95 * lock_from  # before the lock the writer kept up
    # every dropped frame is in a telemetry_dropped event whose span holds it: nothing silent
    gaps = _drop_events(database, sid)
    assert sum(int(g.value) for g in gaps) == stats.dropped
    missing = sorted(set(range(total)) - set(index.tolist()))
    for i in missing:
        t = i / RATE_HZ
        assert any(g.t_s - 1e-6 <= t <= _span_end(g) + 1e-6 for g in gaps), t
    print(
        f"\n[{database.engine.dialect.name}] submit latency p50 {np.median(latency_s) * 1e6:.1f} us, "
        f"p99.9 {np.percentile(latency_s, 99.9) * 1e6:.1f} us, max {latency_s.max() * 1e6:.1f} us; "
        f"dropped {stats.dropped} of {total} ({locked} submitted while locked)"
    )


def _drop_events(database: Database, sid: int) -> list[SafetyEvent]:
    with database.session() as db:
        return list(
            db.scalars(
                select(SafetyEvent)
                .where(SafetyEvent.session_id == sid, SafetyEvent.kind == "telemetry_dropped")
                .order_by(SafetyEvent.t_s)
            )
        )


def _span_end(event: SafetyEvent) -> float:
    """The last dropped frame's time, from the event's message (``…, a-b s``)."""
    return float(event.message.rsplit("-", 1)[1].removesuffix(" s"))


def test_frames_lost_upstream_are_counted_with_their_span(database: Database, sim_runs) -> None:
    frames = list(frames_from_result(sim_runs[40.0]))[:300]
    sid = _running_session(database, "P-GAP")
    with Recorder(database, sid, capacity_frames=len(frames)) as rec:
        for frame in frames[:100]:
            rec.submit(frame)
        rec.note_lost(50, frames[100].t_s, frames[149].t_s)  # a reader a ring behind
        for frame in frames[150:]:
            rec.submit(frame)
    assert rec.stats.dropped == 50 and rec.stats.recorded == 250
    (gap,) = _drop_events(database, sid)
    assert int(gap.value) == 50
    assert gap.t_s == pytest.approx(frames[100].t_s)
    assert _span_end(gap) == pytest.approx(frames[149].t_s, abs=1e-3)
    with database.session() as db:
        assert get_session(db, sid).dropped_frames == 50


def test_a_failing_writer_never_stops_the_loop_and_close_reports_it(
    database: Database, sim_runs
) -> None:
    frames = list(frames_from_result(sim_runs[10.0]))[:400]
    sid = _running_session(database)
    rec = Recorder(database, sid, flush_interval_s=0.05).start()
    for i, frame in enumerate(frames):
        if i == 200:
            assert rec.flush()
            with database.transaction() as db:  # someone deletes the session under it
                db.execute(delete(TherapySession).where(TherapySession.id == sid))
        rec.submit(frame)
        time.sleep(1 / 2000)
    with pytest.raises(RecorderError, match="commit") as info:
        rec.close()
    assert info.value.__cause__ is not None
    assert rec.stats.recorded == 200 and rec.stats.failed_commits >= 1
    assert rec.stats.recorded + rec.stats.dropped <= rec.stats.submitted == 400


def test_recorder_refuses_ended_sessions_and_bad_settings(database: Database) -> None:
    sid = _running_session(database)
    with database.transaction() as db:
        transition(db, sid, "completed")
    with pytest.raises(SessionClosedError, match="completed"):
        Recorder(database, sid).start()
    with pytest.raises(StoreConfigError, match=r"recorder\.capacity_frames = 0"):
        Recorder(database, sid, capacity_frames=0)
    with pytest.raises(StoreConfigError, match=r"recorder\.flush_interval_s"):
        Recorder(database, sid, flush_interval_s=60.0)
    frame = TelemetryFrame(0.0, 0, 0, 0.6, 1, *([np.zeros(3)] * 8))
    assert not Recorder(database, sid).submit(frame)  # not started: refused, never blocks
