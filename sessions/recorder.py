"""The recorder: telemetry from the 200 Hz loop into the store, without ever blocking it.

The loop calls :meth:`Recorder.submit` once per tick. ``submit`` only appends the frame to an
in-memory queue (a fraction of a microsecond, no lock the writer can hold) and returns; a
writer thread drains the queue, packs the frames into float32 chunks and commits them in
batches, together with the per-step metrics it computes as each step ends
(:mod:`sessions.stepmetrics`), safety events, and the session's counters and heartbeat.

With a **spool** (``spool=``: the loop process's own file of every frame,
:mod:`controller.runtime.spool`), the writer reads the frames from the spool instead of the queue:
the store's rows are the spool's rows, in order, so what the server's own queue or the pump could
drop, the spool still has.

Guarantees:

* **never blocks**: the loop never waits for the recorder (the spool is written by the loop
  process, the store by this thread). Without a spool, if the writer falls behind and
  ``capacity_frames`` frames are waiting, new frames are dropped and counted; the count is
  stored in the session (``dropped_frames``) with the next commit, and each run of dropped
  frames becomes a ``telemetry_dropped`` event with its time span (the session view and the
  report show it: nothing is lost silently). With a spool, frames are dropped only where the
  spool itself could not be written (a full disk): counted the same way, logged at error level,
  and the event says so. Events (safety, patient estimates) are never dropped: they are rare;
* **a store fault loses nothing** (with a spool): a commit that fails is reported to
  ``database.health`` (each success reports the store back) and retried with back-off up to
  ``max_backoff_s``; meanwhile the writer holds at most ``backlog_chunks`` chunks of frames in
  memory and leaves the rest in the spool, and once the store takes writes again it commits the
  backlog chunk by chunk. The spool is deleted only after its every row is committed and the
  session has ended (:meth:`close`); one the store could not take by then stays on disk for
  the next start (:func:`sessions.spool_import.import_spools`);
* **at most about a second lost on a crash** (without a spool): the writer commits at least
  every ``flush_interval_s`` (0.5 s), so a process killed with SIGKILL while the writer keeps up
  loses at most ~1 s of telemetry; SQLite's WAL and PostgreSQL keep every committed
  transaction. With a spool, a crash loses nothing: the restarted server imports the tail;
* **a dead owner is found**: each commit refreshes the session's heartbeat; the next start
  marks a session whose process died ``interrupted`` (:func:`sessions.repository.mark_interrupted`).

``submit``/``submit_packed`` must be called from one thread (the loop's, or its pump's); the other ``submit_*`` methods from
any thread. A frame's arrays must not be modified after it is submitted (frames are
immutable by contract).
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sqlalchemy import insert, update
from sqlalchemy.exc import DataError, IntegrityError

from controller.model.conventions import JOINTS
from controller.runtime.spool import SpoolError, SpoolReader
from controller.runtime.telemetry import PACKED_COLUMNS, TelemetryFrame
from sessions.db import Database
from sessions.errors import RecorderError, SessionClosedError, StoreConfigError
from sessions.live_figures import LiveFigures
from sessions.models import SafetyEvent, StepMetric, TelemetryChunk, TherapySession, utcnow
from sessions.repository import _claim, _safety_values, get_session
from sessions.state import TERMINAL_STATES
from sessions.stepmetrics import metrics_from_packed
from sessions.telemetry import chunk_values, next_seq

log = logging.getLogger(__name__)

_STEP = PACKED_COLUMNS.index("step")
_T = PACKED_COLUMNS.index("t_s")
_POLL_S = 0.05
"""Longest the writer sleeps on an empty queue (so heartbeats and flushes stay on time)."""


@dataclass(frozen=True, slots=True)
class RecorderStats:
    """Counters of one recorder (frames)."""

    submitted: int
    dropped: int
    recorded: int
    chunks: int
    failed_commits: int
    backlog: int = 0
    """Frames in the spool (or read from it) not committed yet: what a store fault holds back."""
    in_memory: int = 0
    """Of those, the frames read into memory (at most ``backlog_chunks`` chunks)."""


@dataclass(frozen=True, slots=True)
class _Estimate:
    step: int
    stiffness_nm_per_rad: NDArray[np.float64]  # (3, 2)
    damping_nms_per_rad: NDArray[np.float64] | None


@dataclass(frozen=True, slots=True)
class _Safety:
    values: dict[str, Any]


@dataclass(frozen=True, slots=True)
class _Flush:
    done: threading.Event


_STOP = object()


@dataclass
class _WriterState:
    """What the writer holds between commits (touched by the writer thread only)."""

    rows: list[NDArray[np.float32]] = field(default_factory=list)  # not yet committed
    step_rows: list[NDArray[np.float32]] = field(default_factory=list)  # the step in progress
    metrics: list[dict[str, Any]] = field(default_factory=list)
    safety: list[dict[str, Any]] = field(default_factory=list)
    estimates: dict[int, _Estimate] = field(default_factory=dict)  # steps not finished yet
    estimate_updates: list[_Estimate] = field(default_factory=list)
    flushes: list[_Flush] = field(default_factory=list)
    last_finished_step: int = -1

    def clear_committed(self) -> None:
        self.rows.clear()
        self.metrics.clear()
        self.safety.clear()
        self.estimate_updates.clear()


class Recorder:
    """Records one session's telemetry; a context manager (``with Recorder(...) as rec:``).

    Args:
        database: the open store.
        session_id: a session that has not ended.
        capacity_frames: frames that may wait for the writer before new ones are dropped
            (100 = 0.5 s at 200 Hz).
        flush_interval_s: longest time between commits, s (bounds what a crash loses).
        max_chunk_frames: most frames in one stored chunk (200 = 1 s at 200 Hz).
        clock: monotonic time source, s, for the flush schedule (tests inject a fast one).
        spool: the session's spool file (written by its loop process): the frames are read
            from there, and :meth:`submit`/:meth:`submit_packed` are ignored; None: frames come
            through :meth:`submit`.
        backlog_chunks: with a spool, the most chunks of frames held in memory while the store
            fails (the rest waits in the spool).
        max_backoff_s: longest wait between two tries of a failing commit, s.
        figures: the session's live counters (:class:`~sessions.live_figures.LiveFigures`),
            fed every frame the writer takes, in order: the server's steps, walking time,
            cadence, distance and assistance that every screen shows.

    Raises:
        StoreConfigError: a capacity, interval or chunk size out of range.
    """

    def __init__(
        self,
        database: Database,
        session_id: int,
        *,
        capacity_frames: int = 100,
        flush_interval_s: float = 0.5,
        max_chunk_frames: int = 200,
        clock: Callable[[], float] = time.monotonic,
        spool: str | Path | None = None,
        backlog_chunks: int = 10,
        max_backoff_s: float = 2.0,
        figures: LiveFigures | None = None,
    ) -> None:
        if not (1 <= backlog_chunks <= 1000):
            raise StoreConfigError(
                f"recorder.backlog_chunks = {backlog_chunks}: allowed range is 1-1000"
            )
        if not (0.1 <= max_backoff_s <= 60.0):
            raise StoreConfigError(
                f"recorder.max_backoff_s = {max_backoff_s}: allowed range is 0.1-60 s"
            )
        if not (1 <= capacity_frames <= 100_000):
            raise StoreConfigError(
                f"recorder.capacity_frames = {capacity_frames}: allowed range is 1-100000"
            )
        if not (0.01 <= flush_interval_s <= 10.0):
            raise StoreConfigError(
                f"recorder.flush_interval_s = {flush_interval_s}: allowed range is 0.01-10 s"
            )
        if not (1 <= max_chunk_frames <= 10_000):
            raise StoreConfigError(
                f"recorder.max_chunk_frames = {max_chunk_frames}: allowed range is 1-10000"
            )
        self.database = database
        self.session_id = session_id
        self.figures = figures
        self.capacity_frames = capacity_frames
        self.flush_interval_s = flush_interval_s
        self.max_chunk_frames = max_chunk_frames
        self._clock = clock
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        # Each counter is written by one thread only (so no lock is needed to read them).
        self._submitted = 0  # loop thread
        self._dropped = 0  # loop thread
        self._taken = 0  # writer thread
        self._recorded = 0  # writer thread
        self._chunks = 0  # writer thread
        self._failed_commits = 0  # writer thread
        self._lost = 0  # writer thread: frames taken but never stored
        self._error: BaseException | None = None
        self._gap: list[float] | None = None  # loop thread: [first t, last t, count] dropped
        self._thread: threading.Thread | None = None
        self._accepting = False
        self._closed = False
        self._seq = 0
        self.spool_path = None if spool is None else Path(spool)
        self.backlog_chunks = backlog_chunks
        self.max_backoff_s = max_backoff_s
        self._spool: SpoolReader | None = None
        # writer thread only:
        self._spool_read = 0  # spool rows taken into memory
        self._spool_committed = 0  # spool rows stored
        self._spool_rows = 0  # spool rows the header counted at the last look
        self._spool_lost_seen = 0
        self._spool_behind = False
        self.spool_deleted = False

    # -- the loop's side: cheap and never blocking ---------------------------------------------

    def submit(self, frame: TelemetryFrame) -> bool:
        """Queue one frame for recording; ``False`` (and counted) when the writer is behind.

        Never blocks and never raises for a full queue.
        """
        return self._offer(frame)

    def submit_packed(self, row: NDArray[np.float32]) -> bool:
        """:meth:`submit` for a frame already packed (a row of the loop's shared memory, in
        :data:`~controller.runtime.telemetry.PACKED_COLUMNS` order): no unpacking and repacking."""
        return self._offer(np.asarray(row, dtype=np.float32))

    @property
    def spooled(self) -> bool:
        """The frames come from the loop's spool (:meth:`submit` is ignored)."""
        return self.spool_path is not None

    def _offer(self, item: TelemetryFrame | NDArray[np.float32]) -> bool:
        if not self._accepting or self.spool_path is not None:
            return False
        if self._submitted - self._dropped - self._taken >= self.capacity_frames:
            self._submitted += 1
            self._dropped += 1
            t = float(item.t_s if isinstance(item, TelemetryFrame) else item[_T])
            self._note_gap(t, t, 1)
            return False
        self._submitted += 1
        self._end_gap()
        self._queue.put(item)
        return True

    def note_lost(self, count: int, first_t_s: float, last_t_s: float) -> None:
        """Frames lost before they reached this recorder (a reader that fell a whole ring
        behind): counted and recorded as a gap like the recorder's own drops."""
        if count <= 0 or self.spool_path is not None:  # the spool has them
            return
        self._submitted += count
        self._dropped += count
        self._note_gap(first_t_s, last_t_s, count)
        self._end_gap()

    def _note_gap(self, first_t: float, last_t: float, count: int) -> None:
        if self._gap is None:
            self._gap = [first_t, last_t, float(count)]
        else:
            self._gap[1], self._gap[2] = last_t, self._gap[2] + count

    def _end_gap(self) -> None:
        """A run of dropped frames ended: one event with its span (events are never dropped)."""
        if self._gap is None:
            return
        first, last, count = self._gap
        self._gap = None
        self.submit_safety_event(
            "telemetry_dropped",
            first,
            value=count,
            message=f"{int(count)} telemetry frames not stored, {first:.3f}-{last:.3f} s",
        )

    def submit_patient_estimate(
        self,
        step: int,
        stiffness_nm_per_rad: ArrayLike,
        damping_nms_per_rad: ArrayLike | None = None,
    ) -> None:
        """The estimator's patient impedance of ``step`` (per joint × sub-phase, (3, 2)).

        Stored with that step's metrics, whether the step's metrics are written yet or not.

        Raises:
            StoreConfigError: arrays that are not (3, 2).
        """
        k = np.asarray(stiffness_nm_per_rad, dtype=float)
        b = None if damping_nms_per_rad is None else np.asarray(damping_nms_per_rad, dtype=float)
        if k.shape != (3, 2) or (b is not None and b.shape != (3, 2)):
            raise StoreConfigError(
                "patient estimate: stiffness_nm_per_rad and damping_nms_per_rad must be "
                "(3, 2): joints hip, knee, ankle × sub-phases 1, 2"
            )
        self._queue.put(_Estimate(int(step), k, b))

    def submit_safety_event(
        self,
        kind: str,
        t_s: float,
        *,
        joint: str | None = None,
        value: float | None = None,
        limit: float | None = None,
        message: str = "",
    ) -> None:
        """Record a safety event with the next commit (never dropped).

        Raises:
            StoreConfigError: an empty kind or an unknown joint.
        """
        self._queue.put(_Safety(_safety_values(kind, t_s, joint, value, limit, message)))

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> Recorder:
        """Claim the session for this process and start the writer thread.

        Raises:
            NotFoundError: no such session.
            SessionClosedError: the session has ended.
            RecorderError: the spool cannot be read.
        """
        if self._thread is not None:
            return self
        if self.spool_path is not None and self._spool is None:
            try:
                self._spool = SpoolReader(self.spool_path)
            except SpoolError as err:
                raise RecorderError(f"recorder of session {self.session_id}: {err}") from err
        with self.database.transaction() as db:
            session = get_session(db, self.session_id, lock=True)
            if session.state in TERMINAL_STATES:
                raise SessionClosedError(
                    f"session {self.session_id} is {session.state}: nothing more can be recorded"
                )
            session.telemetry_columns = list(PACKED_COLUMNS)
            _claim(session, utcnow())
            self._seq = next_seq(db, self.session_id)
        self._accepting = True
        self._thread = threading.Thread(
            target=self._run, name=f"recorder-{self.session_id}", daemon=True
        )
        self._thread.start()
        return self

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything submitted so far is committed; ``False`` on timeout."""
        if self._thread is None or not self._thread.is_alive():
            return False
        marker = _Flush(threading.Event())
        self._queue.put(marker)
        return marker.done.wait(timeout_s)

    def close(self, timeout_s: float = 30.0) -> RecorderStats:
        """Stop accepting frames, commit what is left, stop the writer (idempotent).

        Raises:
            RecorderError: the writer could not store some of the data (the cause is chained),
                or did not finish within ``timeout_s``.
        """
        self._accepting = False
        self._end_gap()
        if self._thread is not None and not self._closed:
            self._queue.put(_STOP)
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise RecorderError(
                    f"recorder of session {self.session_id}: the writer did not finish within "
                    f"{timeout_s} s"
                )
        if not self._closed:
            self._closed = True
            self._release_spool()
        if self._error is not None:
            kept = (
                f"; {self._spool_rows - self._spool_committed} frames kept in the spool "
                f"{self.spool_path} for the next start"
                if self.spool_path is not None and not self.spool_deleted
                else ""
            )
            raise RecorderError(
                f"recorder of session {self.session_id}: {self._failed_commits} commit(s) "
                f"failed; {self._dropped + self._lost} frames not recorded{kept}"
            ) from self._error
        return self.stats

    def _release_spool(self) -> None:
        """After the writer's end: delete the spool once its every row is stored."""
        spool, self._spool = self._spool, None
        if spool is None:
            return
        try:
            rows = spool.header().rows
        except OSError:
            rows = -1
        finally:
            spool.close()
        if self._error is None and rows == self._spool_committed and self.spool_path is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.spool_path)
            self.spool_deleted = True

    @property
    def stats(self) -> RecorderStats:
        return RecorderStats(
            submitted=self._submitted,
            dropped=self._dropped + self._lost,
            recorded=self._recorded,
            chunks=self._chunks,
            failed_commits=self._failed_commits,
            backlog=max(0, self._spool_rows - self._spool_committed),
            in_memory=self._spool_read - self._spool_committed,
        )

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_thread", None) is not None and not self._closed:
            warnings.warn(
                f"Recorder of session {self.session_id} was not closed: the last frames may be lost",
                ResourceWarning,
                stacklevel=2,
            )

    # -- the writer thread -------------------------------------------------------------------

    def _run(self) -> None:
        w = _WriterState()
        last_commit = self._clock()
        backoff_s = 0.0
        stopping = False
        while True:
            try:
                if stopping or self._spool_behind:  # a backlog waits: no pause
                    item: Any = self._queue.get_nowait()
                else:
                    item = self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                item = None
            while item is not None:
                if item is _STOP:
                    stopping = True
                elif isinstance(item, TelemetryFrame):
                    self._taken += 1
                    self._take_row(w, item.pack())
                elif isinstance(item, np.ndarray):
                    self._taken += 1
                    self._take_row(w, item)
                elif isinstance(item, _Safety):
                    w.safety.append(item.values)
                elif isinstance(item, _Estimate):
                    w.estimates[item.step] = item
                elif isinstance(item, _Flush):
                    w.flushes.append(item)
                if len(w.rows) >= self.max_chunk_frames:
                    break
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    item = None
            caught_up = self._read_spool(w)
            self._spool_behind = not caught_up
            last = stopping and caught_up
            if last and w.step_rows:
                self._finish_step(w)
            self._route_estimates(w, final=last)
            due = self._clock() - last_commit >= self.flush_interval_s
            if not (due or stopping or w.flushes or len(w.rows) >= self.max_chunk_frames):
                continue
            ok = self._commit(w)
            for _ in range(3 if stopping and not ok else 0):
                time.sleep(0.2)
                ok = self._commit(w)
            if stopping and not ok:
                last = True  # the store is gone at the end: what is left stays in the spool
            if ok:
                w.clear_committed()
                backoff_s = 0.0
            else:
                if self._spool is None:
                    self._shed(w)
                backoff_s = min(self.max_backoff_s, max(0.1, 2.0 * backoff_s))
                if not last:
                    # without a spool the queue fills meanwhile (drops are counted); with
                    # one, the frames wait in the spool
                    time.sleep(backoff_s)
            last_commit = self._clock()
            if caught_up or not ok:
                for marker in w.flushes:
                    marker.done.set()
                w.flushes.clear()
            if last:
                return

    def _read_spool(self, w: _WriterState) -> bool:
        """Take the spool's new rows into memory, at most :attr:`backlog_chunks` chunks
        uncommitted; record frames the spool could not write. True: nothing more waits."""
        spool = self._spool
        if spool is None:
            return True
        try:
            header = spool.header()
        except OSError as err:  # a spool that cannot be read stays where it is
            log.error("recorder of session %s: spool unreadable: %s", self.session_id, err)
            return True
        self._spool_rows = header.rows
        if header.lost > self._spool_lost_seen:
            count = header.lost - self._spool_lost_seen
            self._spool_lost_seen = header.lost
            self._dropped += count  # the writer owns this counter when the frames are spooled
            first, last = header.lost_first_t_s, header.lost_last_t_s
            message = (
                f"{count} telemetry frames not stored, {first:.3f}-{last:.3f} s: the loop "
                "could not write its spool (disk full?)"
            )
            log.error("session %s: %s", self.session_id, message)
            w.safety.append(
                _safety_values("telemetry_dropped", first, None, float(count), None, message)
            )
        room = self.backlog_chunks * self.max_chunk_frames - len(w.rows)
        n = min(header.rows - self._spool_read, max(0, room))
        if n > 0:
            try:
                rows = spool.read(self._spool_read, self._spool_read + n)
            except OSError as err:
                log.error("recorder of session %s: spool unreadable: %s", self.session_id, err)
                return True
            self._spool_read += n
            self._submitted += n
            self._taken += n
            for row in rows:
                self._take_row(w, row)
        return self._spool_read >= header.rows

    def _take_row(self, w: _WriterState, row: NDArray[np.float32]) -> None:
        """A new frame: into the uncommitted chunk and into its step's metrics."""
        if row.shape != (len(PACKED_COLUMNS),):
            self._lost += 1
            return
        if self.figures is not None:
            self.figures.take(row)
        if w.step_rows and row[_STEP] != w.step_rows[-1][_STEP]:
            self._finish_step(w)
        w.step_rows.append(row)
        w.rows.append(row)

    def _finish_step(self, w: _WriterState) -> None:
        rows = np.stack(w.step_rows)
        step = int(rows[0, _STEP])
        estimate = w.estimates.pop(step, None)
        metrics = metrics_from_packed(
            rows,
            None if estimate is None else estimate.stiffness_nm_per_rad,
            None if estimate is None else estimate.damping_nms_per_rad,
        )
        w.metrics.extend({**m, "session_id": self.session_id} for m in metrics)
        w.last_finished_step = max(step, w.last_finished_step)
        w.step_rows.clear()

    def _route_estimates(self, w: _WriterState, *, final: bool) -> None:
        """Estimates of steps already stored become updates of their metric rows."""
        for step in list(w.estimates):
            if step <= w.last_finished_step or final:
                w.estimate_updates.append(w.estimates.pop(step))

    def _shed(self, w: _WriterState) -> None:
        """After a failed commit keep at most 10 chunks' worth; the oldest frames are lost."""
        excess = len(w.rows) - 10 * self.max_chunk_frames
        if excess > 0:
            del w.rows[:excess]
            self._lost += excess

    def _commit(self, w: _WriterState) -> bool:
        """One transaction: chunks, metrics, events, counters and heartbeat. False on failure."""
        frames = len(w.rows)
        chunks = [
            chunk_values(
                self.session_id,
                self._seq + i,
                np.stack(w.rows[start : start + self.max_chunk_frames]),
            )
            for i, start in enumerate(range(0, frames, self.max_chunk_frames))
        ]
        try:
            with self.database.engine.begin() as conn:
                if chunks:
                    conn.execute(insert(TelemetryChunk), chunks)
                if w.metrics:
                    conn.execute(insert(StepMetric), w.metrics)
                if w.safety:
                    conn.execute(
                        insert(SafetyEvent),
                        [{**v, "session_id": self.session_id} for v in w.safety],
                    )
                for est in w.estimate_updates:
                    self._update_estimate(conn, est)
                counted = {} if self.figures is None else {"figures": self.figures.snapshot()}
                conn.execute(
                    update(TherapySession)
                    .where(TherapySession.id == self.session_id)
                    .values(
                        recorded_frames=TherapySession.recorded_frames + frames,
                        dropped_frames=self._dropped + self._lost,
                        heartbeat_at=utcnow(),
                        **counted,
                    )
                )
        except (IntegrityError, DataError) as err:  # rows the database will never take
            self._failed_commits += 1
            self._error = err
            log.error(
                "recorder of session %s: the database refused %d metric rows (%s); they are "
                "dropped so that the telemetry can be stored",
                self.session_id,
                len(w.metrics),
                err.orig,
            )
            w.metrics.clear()  # computed here from the frames: the frames themselves are kept
            return False
        except Exception as err:  # the loop must go on: keep the data, retry, count losses
            self._failed_commits += 1
            self._error = err
            reason = str(getattr(err, "orig", None) or err).splitlines()[0][:200]
            self.database.health.report_failure(reason)
            log.warning("recorder of session %s: commit failed: %s", self.session_id, reason)
            return False
        self.database.health.report_ok()
        self._seq += len(chunks)
        self._chunks += len(chunks)
        self._recorded += frames
        if self._spool is not None:
            self._spool_committed += frames
        self._error = None
        return True

    def _update_estimate(self, conn: Any, est: _Estimate) -> None:
        for i, joint in enumerate(JOINTS):
            for s in (1, 2):
                values: dict[str, float | None] = {
                    "patient_stiffness_nm_per_rad": float(est.stiffness_nm_per_rad[i, s - 1])
                }
                if est.damping_nms_per_rad is not None:
                    values["patient_damping_nms_per_rad"] = float(est.damping_nms_per_rad[i, s - 1])
                conn.execute(
                    update(StepMetric)
                    .where(
                        StepMetric.session_id == self.session_id,
                        StepMetric.step == est.step,
                        StepMetric.subphase == s,
                        StepMetric.joint == joint,
                    )
                    .values(**values)
                )
