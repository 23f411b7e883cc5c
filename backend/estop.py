"""The e-stop: its one door (:class:`EStopService`), the latch that survives a restart, and
the audit trail that never delays it.

:class:`EStopService` is what the REST route and the socket both call: :meth:`~EStopService.press`
sets every attached loop's e-stop word (zero torque from its next tick, through shared
memory: no database, no worker thread), then makes the latch durable and reports the tick
from which each loop is at zero torque; :meth:`~EStopService.reset` clears the latch only.
A session's loop is attached when it starts and detached when it ends; a start is refused
while the latch holds, and a press and a start never interleave, so a start is either refused
or reached.

The latch is one small JSON file next to the database (the data directory), written
atomically — a temporary file, fsynced, renamed over the old one, the directory fsynced — before
the e-stop's reply leaves, so a server that restarts (or crashes) after an e-stop comes back
latched, and sessions stay refused until a therapist resets it.

The session coordinator's audit entries (e-stops and resets, starts, hand-overs, safety
resets) all go through one :class:`AuditWriter`: a thread of its own (started by
:meth:`AuditWriter.start`) that writes them after the reply, retrying while the database is
locked or down; a failed write is logged, never turned into the caller's error. (A route
that changes the store itself, such as discarding a session, writes its record in the same
transaction instead.)

Where the e-stop listener runs (:meth:`EStopService.start_listener`, the server does it at
start), the words are the listener's: a press only sends it one message (microseconds, no
lock, no thread) and the listener, a process of its own at real-time priority, sets every
word; the server then waits for the loops' acknowledgements, asynchronously. The listener
also takes presses from a hardware button's driver (:mod:`backend.estop_listener`) and tells
the service, which latches, persists and audits them like any other press. Should the
listener be gone, the service sets the words itself (logged as an error).

A reply that left before the latch was on disk (``durable: false``) is followed by a
``latch_durable`` audit entry when the write completes; :attr:`EStopService.on_disk` says
whether the latch in force is the one on disk (the health endpoint shows it).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import queue
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fastapi import HTTPException

from backend.estop_listener import DoorSettings, EStopListener, EStopListenerError
from backend.security import Principal, read_token
from controller.runtime.safety_block import SafetyBlock, acknowledgement
from sessions.db import Database
from sessions.models import AuditRecord

LOG = logging.getLogger(__name__)
LATCH_FILE = "estop-latch.json"
LATCH_REPLY_WAIT_S = 0.1
"""Longest an e-stop's reply waits for the latch's fsync (it says whether it was done)."""
ACK_WAIT_S = 0.05
"""Longest an e-stop's reply waits for the loops to acknowledge (a loop still starting reads
the latched word at its first tick)."""
LISTENER_REPLY_S = 0.2
"""Longest a press waits for the listener to say it set the words before the server sets
them itself (a listener that slow is taken for gone)."""


@dataclass(frozen=True, slots=True)
class LatchState:
    latched: bool
    by: str = ""
    at: str = ""
    """ISO time of the last change (UTC)."""


class EStopLatch:
    """The global e-stop latch, in memory and in ``directory/estop-latch.json``.

    Args:
        directory: where the file lives (created if missing).
    """

    def __init__(self, directory: Path) -> None:
        self.path = Path(directory) / LATCH_FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self.state = self._load()
        self.on_disk = self.state
        """The state last written to the file (the one read at start, until a write)."""

    @property
    def latched(self) -> bool:
        return self.state.latched

    def _load(self) -> LatchState:
        try:
            data = json.loads(self.path.read_text("utf-8"))
        except FileNotFoundError:
            return LatchState(False)
        except (OSError, ValueError) as err:  # unreadable: the safe reading is "latched"
            LOG.error("e-stop latch file %s unreadable (%s): treated as latched", self.path, err)
            return LatchState(True, "unreadable latch file")
        return LatchState(
            bool(data.get("latched", True)), str(data.get("by", "")), str(data.get("at", ""))
        )

    def set(self, latched: bool, by: str) -> LatchState:
        """Change the latch and make it durable before returning."""
        state = self.mark(latched, by)
        self.persist()
        return state

    def mark(self, latched: bool, by: str) -> LatchState:
        """Change the latch in memory only (in force at once); :meth:`persist` writes it."""
        state = LatchState(latched, by, datetime.now(UTC).isoformat(timespec="seconds"))
        self.state = state
        return state

    def persist(self) -> None:
        """Write the latch as it is now (atomic, fsynced); safe from any thread."""
        with self._lock:
            state = self.state
            self._write(state)
            self.on_disk = state

    def _write(self, state: LatchState) -> None:
        payload = json.dumps({"latched": state.latched, "by": state.by, "at": state.at})
        directory = self.path.parent
        fd, tmp = tempfile.mkstemp(prefix=".estop-", dir=directory)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(payload)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        with contextlib.suppress(OSError):  # not every file system lets a directory be synced
            dir_fd = os.open(directory, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)


class AuditWriter:
    """Writes audit records from its own thread, retrying, so no caller waits on the database.

    Args:
        database: where the records go.
        retry_s: pause between attempts while a write fails.
        attempts: tries per record before it is logged as lost.
    """

    def __init__(self, database: Database, retry_s: float = 0.5, attempts: int = 120) -> None:
        self.database = database
        self.retry_s = retry_s
        self.attempts = attempts
        self._queue: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="audit-writer", daemon=True)

    def start(self) -> AuditWriter:
        """Start writing (records submitted before wait in the queue)."""
        self._thread.start()
        return self

    def submit(self, actor: str, action: str, subject: str, details: dict[str, Any]) -> None:
        """Queue one record (never blocks)."""
        self._queue.put(
            {
                "actor": actor,
                "action": action,
                "subject": subject,
                "details": details,
                "at": datetime.now(UTC),
            }
        )

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Wait until every queued record is written (tests, shutdown)."""
        deadline = time.monotonic() + timeout_s
        while self._queue.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.01)
        return not self._queue.unfinished_tasks

    def close(self, timeout_s: float = 5.0) -> None:
        if not self._thread.is_alive():
            return
        self.flush(timeout_s)
        self._queue.put(None)
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            record = self._queue.get()
            try:
                if record is None:
                    return
                self._write(record)
            finally:
                self._queue.task_done()

    def _write(self, record: dict[str, Any]) -> None:
        for attempt in range(1, self.attempts + 1):
            try:
                with self.database.transaction() as db:
                    db.add(AuditRecord(**record))
                return
            except Exception as err:  # locked, disconnected ...: try again, never give up quietly
                if attempt == self.attempts:
                    LOG.error("audit record lost after %d attempts: %s (%s)", attempt, record, err)
                    return
                LOG.warning("audit write failed (attempt %d): %s", attempt, err)
                time.sleep(self.retry_s)


@dataclass(frozen=True, slots=True)
class EStopPress:
    """What one press did."""

    sessions: list[int]
    """The sessions whose loops it reached."""
    ticks: dict[str, int | str]
    """Per session, the tick from which its torque is zero, ``"starting"`` for a loop that has
    not ticked yet (its first tick reads the latched word), ``"ended"`` for one that ended."""
    durable: bool
    """Whether the latch was on disk when the reply left (the write goes on otherwise)."""
    latch: LatchState
    acknowledged: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per session whose loop acknowledged: ``tick``, the ``generation`` and the ``estop``
    value it acted on, and ``at_ns`` (``time.monotonic_ns()`` of the acknowledgement)."""
    received_ns: int = 0
    """``time.monotonic_ns()`` when the press reached whoever set the words."""
    set_ns: int = 0
    """``time.monotonic_ns()`` when every word was set."""
    via: str = "server"
    """Who set the words: ``listener`` (the e-stop listener process) or ``server``."""
    generations: dict[str, int] = field(default_factory=dict)
    """Per session, the generation of its word this press set (what its loop acknowledges)."""


@dataclass(frozen=True, slots=True)
class SentPress:
    """A press sent to the listener ahead of its handler (:meth:`EStopService.send_press`)."""

    by: str
    received_ns: int
    future: Future[dict[str, Any]] | None
    """The listener's reply; None: no listener (the handler sets the words itself)."""


SENT_KEY = "exotutor.estop_sent"
"""Where :class:`EStopFirst` leaves its :class:`SentPress` in the request's ASGI scope."""


def is_press(scope: Any) -> bool:
    """Whether an ASGI scope is a REST e-stop press (``POST /api/estop``)."""
    return (
        scope.get("type") == "http"
        and scope.get("method") == "POST"
        and scope.get("path") == "/api/estop"
    )


def send_early(state: Any, scope: Any) -> None:
    """Send the press of a ``POST /api/estop`` whose bearer token is correctly signed to the
    e-stop listener now, and leave it in the scope (:data:`SENT_KEY`) for the route to finish.
    Once per request: a scope that holds a sent press is left alone. A request without a
    valid token goes on untouched (the route answers 401).

    Args:
        state: the application's ``state`` (its ``manager`` and ``secret_key``).
        scope: the request's ASGI scope, its headers read.
    """
    manager = getattr(state, "manager", None)
    if state is None or manager is None or SENT_KEY in scope:
        return
    token = ""
    for name, value in scope.get("headers", ()):
        if name == b"authorization":
            scheme, _, token = value.decode("latin-1").partition(" ")
            if scheme.lower() != "bearer":
                token = ""
            break
    if not token:
        return
    try:
        principal = read_token(state.secret_key, token.strip())
    except HTTPException:
        return
    scope[SENT_KEY] = manager.estop.send_press(principal.username)


class EStopFirst:
    """ASGI middleware, outermost: a ``POST /api/estop`` with a correctly signed bearer token
    is sent to the e-stop listener before anything else of the server runs for it (the other
    middleware, the routing, the dependencies); the route then finishes what was sent. Where
    the server parses requests with :mod:`backend.estop_parse`, the press was sent earlier
    still, as its headers were read, and this does nothing.

    Args:
        app: the application it wraps.
    """

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if is_press(scope):
            send_early(getattr(scope.get("app"), "state", None), scope)
        await self.app(scope, receive, send)


def _press_details(sessions: list[int], via: str, origin: str | None) -> dict[str, Any]:
    """A press's audit details: the sessions reached, who set the words, and the server
    that sent it on (``forwarded_by``), if one did."""
    details: dict[str, Any] = {"sessions": sessions, "via": via}
    if origin is not None:
        details["forwarded_by"] = origin
    return details


class EStopService:
    """The global e-stop: press it, reset it, and the loops it reaches.

    Args:
        latch: the durable latch (read at construction: a restart comes back latched).
        audit: where presses and resets are recorded, after the reply.
        reply_wait_s: longest a press waits for the latch's fsync (:data:`LATCH_REPLY_WAIT_S`).
        ack_wait_s: longest a press waits for the loops' acknowledgements.
    """

    def __init__(
        self,
        latch: EStopLatch,
        audit: AuditWriter,
        *,
        reply_wait_s: float = LATCH_REPLY_WAIT_S,
        ack_wait_s: float = ACK_WAIT_S,
    ) -> None:
        self.latch = latch
        self.audit = audit
        self.reply_wait_s = reply_wait_s
        self.ack_wait_s = ack_wait_s
        self._words: dict[int, SafetyBlock] = {}
        self._lock = threading.Lock()
        # no thread until the first write; one writer keeps the latch's writes in order
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="estop-latch")
        self.listener: EStopListener | None = None
        self.on_heard: Callable[[str], None] | None = None
        """Told the presser's name after a press from the button or the door (the manager
        sends it on to the other servers of the database)."""

    @property
    def latched(self) -> bool:
        return self.latch.latched

    @property
    def state(self) -> LatchState:
        return self.latch.state

    @property
    def on_disk(self) -> bool:
        """Whether the latch in force is the one on disk (a restart now would come back so)."""
        return self.latch.on_disk == self.latch.state

    @property
    def button_socket(self) -> Path | None:
        """Where a hardware button's driver sends its datagram (None: no listener)."""
        listener = self.listener
        return listener.socket_path if listener is not None and listener.alive else None

    def acknowledgements(self) -> dict[str, dict[str, Any]]:
        """Per attached loop, what it last acknowledged (see :attr:`EStopPress.acknowledged`):
        how a press from the button, whose answer carries none, is followed to the torque."""
        out: dict[str, dict[str, Any]] = {}
        for session_id, word in list(self._words.items()):
            generation = word.acknowledged_generation
            if generation >= 0:
                out[str(session_id)] = {
                    "tick": word.acknowledged_tick(generation),
                    "generation": generation,
                    "estop": word.acknowledged_estop,
                    "at_ns": word.acknowledged_ns,
                }
        return out

    @property
    def direct_port(self) -> int | None:
        """The port of the listener's HTTP door (:mod:`backend.estop_http`); None: no door."""
        listener = self.listener
        return listener.http_port if listener is not None and listener.alive else None

    def start_listener(
        self, directory: Path | None, priority: int = 0, door: DoorSettings | None = None
    ) -> bool:
        """Hand the words to an e-stop listener process (its button socket in ``directory``,
        its HTTP door as ``door`` says).

        Returns:
            False (logged) if it did not come up: the service then sets the words itself.
        """
        listener = EStopListener(
            directory,
            latched=self.latch.latched,
            priority=priority,
            on_event=self._heard,
            door=door,
        )
        try:
            listener.start()
            with self._lock:
                words = dict(self._words)
            for session_id, word in words.items():
                listener.call({"op": "attach", "session": session_id}, [word.fileno()])
        except EStopListenerError as err:
            LOG.error("e-stop listener not started (%s): the server sets the words itself", err)
            listener.close()
            return False
        self.listener = listener
        return True

    def attach(self, session_id: int, word: SafetyBlock) -> bool:
        """Reach this session's loop through ``word`` from now on.

        Returns:
            False while the e-stop is latched: the start must be refused (nothing attached).
        """
        with self._lock:
            if self.latch.latched:
                return False
            self._words[session_id] = word
            listener = self.listener
        if listener is None or not listener.alive:
            return True
        try:  # the listener decides: a press and an attach are serialised there
            reply = listener.call({"op": "attach", "session": session_id}, [word.fileno()])
        except EStopListenerError as err:
            LOG.error("e-stop listener did not take session %s's word: %s", session_id, err)
            return True
        if reply.get("ok"):
            return True
        with self._lock:
            self._words.pop(session_id, None)
        return False

    def detach(self, session_id: int) -> None:
        """The session's loop ended: a press no longer reaches it."""
        with self._lock:
            self._words.pop(session_id, None)
            listener = self.listener
        if listener is not None and listener.alive:
            with contextlib.suppress(EStopListenerError):
                listener.request({"op": "detach", "session": session_id})

    def send_press(self, by: str) -> SentPress:
        """Send a press to the listener now (microseconds, never blocks): the words are set
        as this returns; :meth:`press` then does the rest. Callable from any thread."""
        received_ns = time.monotonic_ns()
        listener = self.listener
        future: Future[dict[str, Any]] | None = None
        if listener is not None and listener.alive:
            try:
                future = listener.request({"op": "press", "by": by})
            except EStopListenerError as err:
                LOG.error("e-stop listener: press not sent (%s): the server acts itself", err)
        return SentPress(by, received_ns, future)

    async def press(
        self, principal: Principal, sent: SentPress | None = None, origin: str | None = None
    ) -> EStopPress:
        """Latch the e-stop: every attached loop's word is set (zero torque from its next
        tick), then the latch is made durable, waiting at most ``reply_wait_s``.

        With the listener, the first thing done is one message to it (it sets the words),
        or it was done already (``sent``: :meth:`send_press`, by :class:`EStopFirst` or the
        socket); without, the words are set here, on the event loop. Either way no database
        and no worker thread stand between the press and the loops. ``origin``: the server
        that sent the press on (:mod:`backend.estop_forward`), recorded in its audit row.
        """
        if sent is None or sent.by != principal.username:
            sent = self.send_press(principal.username)
        received_ns = sent.received_ns
        reply = await self._listener_reply(sent.future)
        via = "listener"
        if reply is None:
            via = "server"
            with self._lock:
                generations = {sid: word.set_estop(True) for sid, word in self._words.items()}
                self.latch.mark(True, principal.username)
            set_ns = time.monotonic_ns()
        else:
            generations = {int(k): int(v) for k, v in reply["generations"].items()}
            received_ns, set_ns = int(reply["received_ns"]), int(reply["set_ns"])
            self.latch.mark(True, principal.username)
        sessions = sorted(generations)
        self.audit.submit(
            principal.username, "estop", "all sessions", _press_details(sessions, via, origin)
        )
        (ticks, acknowledged), durable = await asyncio.gather(
            self._acknowledged(generations), self._persist(self.reply_wait_s, principal.username)
        )
        return EStopPress(
            sessions,
            ticks,
            durable,
            self.latch.state,
            acknowledged,
            received_ns,
            set_ns,
            via,
            {str(sid): generation for sid, generation in generations.items()},
        )

    async def press_sessions(
        self,
        principal: Principal,
        session_ids: list[int],
        subject: str,
        origin: str | None = None,
    ) -> EStopPress:
        """One device's e-stop: only ``session_ids``' words are set (zero torque from their
        next tick), through the listener as a global press is; the latch is not touched, so
        every other loop runs on and other devices may start. The session stays at zero
        torque until the e-stop's reset (:meth:`reset` clears every word) and its Resume.
        One audit row, on ``subject`` (e.g. ``device NAME``)."""
        received_ns = time.monotonic_ns()
        reply = await self._listener_call(
            {"op": "press", "by": principal.username, "sessions": list(session_ids)}
        )
        via = "listener"
        if reply is None:
            via = "server"
            with self._lock:
                generations = {
                    sid: self._words[sid].set_estop(True)
                    for sid in session_ids
                    if sid in self._words
                }
            set_ns = time.monotonic_ns()
        else:
            generations = {int(k): int(v) for k, v in reply["generations"].items()}
            received_ns, set_ns = int(reply["received_ns"]), int(reply["set_ns"])
        sessions = sorted(generations)
        self.audit.submit(
            principal.username, "estop", subject, _press_details(sessions, via, origin)
        )
        ticks, acknowledged = await self._acknowledged(generations)
        return EStopPress(
            sessions,
            ticks,
            True,
            self.latch.state,
            acknowledged,
            received_ns,
            set_ns,
            via,
            {str(sid): generation for sid, generation in generations.items()},
        )

    async def reset(self, principal: Principal) -> list[int]:
        """Clear the latch only (a therapist, after checking the patients), durably: every
        session stays paused at zero torque until someone presses its Resume (a ramp from
        zero); a session's own safety stops stay.

        Returns:
            The sessions whose loops it reached.
        """
        reply = await self._listener_call({"op": "reset", "by": principal.username})
        with self._lock:
            self.latch.mark(False, principal.username)
            words = dict(self._words)
            if reply is None:
                for word in words.values():
                    word.set_estop(False)
        ids = sorted(words)
        self.audit.submit(principal.username, "estop_reset", "all sessions", {"sessions": ids})
        await self._persist(None, principal.username)
        return ids

    def close(self) -> None:
        """End the listener; wait for the latch's pending writes."""
        listener, self.listener = self.listener, None
        if listener is not None:
            listener.close()
        self._writer.shutdown(wait=True)

    async def _listener_call(self, message: dict[str, Any]) -> dict[str, Any] | None:
        """The listener's reply, or None (logged) where it is not running or did not answer."""
        listener = self.listener
        if listener is None or not listener.alive:
            return None
        try:
            future = listener.request(message)  # sent now: the words are set as this returns
        except EStopListenerError as err:
            LOG.error("e-stop listener: %s not sent (%s): the server acts itself", message, err)
            return None
        return await self._listener_reply(future)

    async def _listener_reply(self, future: Future[dict[str, Any]] | None) -> dict[str, Any] | None:
        if future is None:
            return None
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), LISTENER_REPLY_S)
        except (EStopListenerError, TimeoutError) as err:
            LOG.error("e-stop listener did not answer (%s): the server acts itself", err)
            return None

    def _heard(self, event: dict[str, Any]) -> None:
        """A press the listener took from the button socket or its HTTP door (its reader
        thread): the words are set already; latch, persist and audit it as any other press."""
        if event.get("event") != "press":
            return
        by = str(event.get("by") or "button")
        self.latch.mark(True, by)
        via = str(event.get("via") or "button")
        details: dict[str, Any] = {"sessions": list(event.get("sessions", [])), "via": via}
        if via == "button":
            details.update(uid=event.get("uid"), pid=event.get("pid"))
        self.audit.submit(by, "estop", "all sessions", details)
        started = time.monotonic()

        def write() -> None:
            try:
                self.latch.persist()
            except OSError as err:
                LOG.error(
                    "e-stop latch not written (%s): a restart would not come back latched", err
                )
                return
            details = {"latched": True, "after_ms": round(1e3 * (time.monotonic() - started))}
            self.audit.submit(by, "latch_durable", "all sessions", details)

        with contextlib.suppress(RuntimeError):  # shut down: close() waited for the writes
            self._writer.submit(write)
        if self.on_heard is not None:
            self.on_heard(by)

    async def _persist(self, wait_s: float | None, by: str) -> bool:
        """Make the latch durable (fsync) on the writer's thread: neither the event loop nor
        the web server's thread pool waits on the disk. A busy disk can take seconds: the
        e-stop acted already, so a press waits ``wait_s`` at most (None: until done) and says
        whether the latch was on disk by then; the write goes on, :meth:`close` waits for it,
        and a ``latch_durable`` audit entry records when it was done."""
        started = time.monotonic()
        write = asyncio.get_running_loop().run_in_executor(self._writer, self.latch.persist)
        try:
            if wait_s is None:
                await write
                return True
            await asyncio.wait_for(asyncio.shield(write), wait_s)
        except TimeoutError:
            latched = self.latch.latched

            def done(future: asyncio.Future[None]) -> None:
                if future.cancelled() or future.exception() is not None:
                    LOG.error("e-stop latch not written: %s", future)
                    return
                after_ms = round(1e3 * (time.monotonic() - started))
                details = {"latched": latched, "after_ms": after_ms}
                self.audit.submit(by, "latch_durable", "all sessions", details)

            write.add_done_callback(done)
            return False
        except OSError as err:  # a full or read-only disk: in force in memory, not on disk
            LOG.error("e-stop latch not written to %s: %s", self.latch.path, err)
            return False
        return True

    async def _acknowledged(
        self, generations: dict[int, int]
    ) -> tuple[dict[str, int | str], dict[str, dict[str, Any]]]:
        """Per session, the tick from which its torque is zero (see :attr:`EStopPress.ticks`),
        and what each loop acknowledged (see :attr:`EStopPress.acknowledged`)."""
        deadline = time.monotonic() + self.ack_wait_s
        out: dict[str, int | str] = {}
        acked: dict[str, dict[str, Any]] = {}
        pending = dict(generations)
        while True:
            for session_id, generation in list(pending.items()):
                word = self._words.get(session_id)
                ack = acknowledgement(word, generation) if word is not None else None
                if ack is not None:
                    acked[str(session_id)] = ack
                if ack is not None or word is None:
                    out[str(session_id)] = ack["tick"] if ack is not None else "ended"
                    del pending[session_id]
            if not pending or time.monotonic() >= deadline:
                break
            await asyncio.sleep(0.001)
        for session_id in pending:
            out[str(session_id)] = "starting"
        return out, acked
