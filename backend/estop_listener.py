"""The e-stop listener: a small process of its own that owns every loop's e-stop word.

What it promises: a press reaches every attached loop's word within a few hundred
microseconds of reaching this process, whatever the server is doing. The listener shares
nothing with the web server but the words: not its event loop, not its thread pool, not its
locks, not its GIL. It runs one thread, blocked in ``poll`` on two sockets, imports nothing but
the standard library and :mod:`controller.runtime.safety_block`, and asks for ``SCHED_FIFO``
(where allowed) so that a busy server's threads cannot keep it off the CPU.

Two sockets:

* **control** (a ``SOCK_SEQPACKET`` socket pair with the server, inherited at spawn): the
  server attaches a session's word (its memory file passed with ``SCM_RIGHTS``), detaches it,
  presses, resets. One JSON object per message, answered with the same ``id``. Its end (EOF)
  means the server is gone: the listener exits.
* **button** (a ``SOCK_DGRAM`` Unix socket, ``estop.sock`` in the data directory, mode 0660):
  a hardware button's driver, or any local process of the server's user or group, sends the
  datagram ``ESTOP`` (optionally followed by a space and a label of up to 64 characters,
  e.g. ``ESTOP bedside-2``). Every word is latched before anything else happens; a sender
  with a bound address gets one JSON datagram back (``{"ok": true, "sessions": [...],
  "generations": {...}, "set_ns": ...}``), and the server is told (an ``event``), so the latch
  is made durable and the press audited as it is for the REST and socket presses. The button
  socket only presses: a reset needs a therapist, through the server.

The words are a level (:mod:`controller.runtime.safety_block`): one press latches, a second
is harmless; the listener is their one writer while it runs, so generations never race.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.runtime.safety_block import SafetyBlock, acknowledgement

LOG = logging.getLogger(__name__)

SOCKET_NAME = "estop.sock"
"""The button socket's file name in the data directory."""
PRESS = b"ESTOP"
"""The datagram a button's driver sends (optionally followed by a space and a label)."""
LABEL_MAX = 64
MESSAGE_MAX = 65536
START_TIMEOUT_S = 20.0
ACK_WAIT_S = 0.05
"""Longest the HTTP door's reply waits for the loops' acknowledgements (the server's too)."""
SECRET_ENV = "EXOTUTOR_ESTOP_SECRET"
ALGORITHM_ENV = "EXOTUTOR_ESTOP_TOKEN_ALGORITHM"
"""How the server hands the listener its token key (the environment, never the command line,
which every user of the machine can read)."""
_UCRED = struct.Struct("3i")


# -- the listener process ----------------------------------------------------------------------


class _Listener:
    def __init__(self, control: socket.socket, button: socket.socket | None, latched: bool):
        self.control = control
        self.button = button
        self.latched = latched
        self.blocks: dict[int, SafetyBlock] = {}
        self.lock = threading.Lock()
        """Serialises the poll thread's work with the HTTP door's presses."""

    def press_from_door(self, by: str, received_ns: int) -> dict[str, Any]:
        """A press from the HTTP door (one of its threads): the words first, then the server
        is told, then the reply waits up to :data:`ACK_WAIT_S` for the loops' ticks."""
        with self.lock:
            pressed = self.press(received_ns)
            blocks = dict(self.blocks)
            event = dict(pressed, event="press", by=by, via="direct")
            with contextlib.suppress(OSError):
                self.control.send(json.dumps(event).encode())
        generations = {int(k): int(v) for k, v in pressed["generations"].items()}
        ticks: dict[str, int | str] = {}
        acknowledged: dict[str, dict[str, Any]] = {}
        deadline = time.monotonic() + ACK_WAIT_S
        while True:
            for sid, generation in list(generations.items()):
                ack = acknowledgement(blocks[sid], generation)
                if ack is not None:
                    acknowledged[str(sid)] = ack
                    ticks[str(sid)] = ack["tick"]
                    del generations[sid]
            if not generations or time.monotonic() >= deadline:
                break
            time.sleep(0.0002)
        ticks.update({str(sid): "starting" for sid in generations})
        return dict(
            pressed, latched=True, by=by, ticks=ticks, acknowledged=acknowledged, via="direct"
        )

    def press(self, received_ns: int, sessions: list[int] | None = None) -> dict[str, Any]:
        """Set the words: every one (the global e-stop, which latches), or only those of
        ``sessions`` (one device's e-stop: the latch stays as it is)."""
        if sessions is None:
            self.latched = True
            blocks = self.blocks
        else:
            blocks = {sid: self.blocks[sid] for sid in sessions if sid in self.blocks}
        generations = {str(sid): block.set_estop(True) for sid, block in blocks.items()}
        set_ns = time.monotonic_ns()
        return {
            "ok": True,
            "sessions": sorted(blocks),
            "generations": generations,
            "received_ns": received_ns,
            "set_ns": set_ns,
        }

    def on_control(self, message: dict[str, Any], fds: list[int], received_ns: int) -> None:
        op = message.get("op")
        reply: dict[str, Any] = {"id": message.get("id")}
        if op == "press":
            only = message.get("sessions")
            reply.update(self.press(received_ns, None if only is None else [int(x) for x in only]))
        elif op == "attach":
            sid = int(message["session"])
            if not fds:
                reply.update(ok=False, error="attach: no memory file passed")
            else:
                block = SafetyBlock(fd=fds.pop(0))
                if self.latched:  # refused: the start fails; its word comes up latched anyway
                    block.set_estop(True)
                    block.close()
                    reply.update(ok=False, latched=True)
                else:
                    old = self.blocks.pop(sid, None)
                    if old is not None:
                        old.close()
                    self.blocks[sid] = block
                    reply.update(ok=True, latched=False)
        elif op == "detach":
            gone = self.blocks.pop(int(message["session"]), None)
            if gone is not None:
                gone.close()
            reply.update(ok=True)
        elif op == "reset":
            self.latched = False
            generations = {str(s): b.set_estop(False) for s, b in self.blocks.items()}
            reply.update(ok=True, sessions=sorted(self.blocks), generations=generations)
        elif op == "state":
            reply.update(ok=True, latched=self.latched, sessions=sorted(self.blocks))
        else:
            reply.update(
                ok=False, error=f"op = {op!r}: allowed press, attach, detach, reset, state"
            )
        for fd in fds:  # descriptors nobody took
            os.close(fd)
        self.control.send(json.dumps(reply).encode())

    def on_button(self) -> None:
        assert self.button is not None
        data, ancillary, _flags, address = self.button.recvmsg(512, socket.CMSG_SPACE(_UCRED.size))
        received_ns = time.monotonic_ns()
        if not data.upper().startswith(PRESS):
            self._answer(address, {"ok": False, "error": "send ESTOP (optionally: ESTOP label)"})
            return
        pressed = self.press(received_ns)  # the words first, everything else after
        label = data[len(PRESS) :].decode("utf-8", "replace").strip()[:LABEL_MAX]
        uid = pid = None
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                pid, uid, _gid = _UCRED.unpack(payload[: _UCRED.size])
        by = f"button {label}".strip() if label else "button"
        event = dict(pressed, event="press", by=by, uid=uid, pid=pid)
        with contextlib.suppress(OSError):
            self.control.send(json.dumps(event).encode())
        self._answer(address, pressed)

    def _answer(self, address: Any, reply: dict[str, Any]) -> None:
        if address and self.button is not None:
            with contextlib.suppress(OSError):
                self.button.sendto(json.dumps(reply).encode(), address)

    def run(self, http_port: int | None = None) -> None:
        poller = select.poll()
        poller.register(self.control, select.POLLIN)
        if self.button is not None:
            poller.register(self.button, select.POLLIN)
        ready = {"event": "ready", "pid": os.getpid(), "http_port": http_port}
        self.control.send(json.dumps(ready).encode())
        while True:
            for fd, _mask in poller.poll():
                if self.button is not None and fd == self.button.fileno():
                    with self.lock:
                        self.on_button()
                    continue
                try:
                    data, fds, _flags, _addr = socket.recv_fds(self.control, MESSAGE_MAX, 8)
                except OSError:
                    return
                received_ns = time.monotonic_ns()
                if not data:
                    return  # the server is gone
                with self.lock:
                    self.on_control(json.loads(data), list(fds), received_ns)


def _realtime(priority: int | None) -> None:
    if not priority:
        return
    with contextlib.suppress(AttributeError, PermissionError, OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


def _bind_button(path: Path) -> socket.socket | None:
    """The button socket, or None (logged) where its path cannot be bound."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        sock.bind(str(path))
        os.chmod(path, 0o660)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
    except OSError as err:
        LOG.error("e-stop button socket %s not bound (%s): REST and socket presses only", path, err)
        sock.close()
        return None
    return sock


def _open_door(listener: _Listener, args: argparse.Namespace) -> Any:
    """The HTTP door (:class:`backend.estop_http.EStopDoor`) or None (logged): without it,
    presses come through the web server and the button socket only."""
    secret = os.environ.pop(SECRET_ENV, "")
    if not args.http_host or not secret:
        return None
    from backend.estop_http import EStopDoor

    try:
        return EStopDoor(
            listener.press_from_door,
            secret=secret,
            algorithm=os.environ.pop(ALGORITHM_ENV, "HS256"),
            host=args.http_host,
            port=args.http_port,
            tls_cert=args.tls_cert,
            tls_key=args.tls_key,
        ).start()
    except (OSError, ValueError) as err:
        LOG.error("e-stop HTTP door not opened on port %s (%s)", args.http_port, err)
        return None


def main(argv: Sequence[str] | None = None) -> None:
    """The listener process (spawned by :class:`EStopListener`)."""
    parser = argparse.ArgumentParser(prog="python -m backend.estop_listener")
    parser.add_argument("--control-fd", type=int, required=True)
    parser.add_argument("--socket", type=Path)
    parser.add_argument("--latched", type=int, default=0)
    parser.add_argument("--priority", type=int, default=0)
    parser.add_argument("--http-host", help="serve the HTTP door (backend.estop_http) here")
    parser.add_argument("--http-port", type=int, default=0)
    parser.add_argument("--tls-cert", type=Path)
    parser.add_argument("--tls-key", type=Path)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s estop-listener: %(message)s")
    import gc

    gc.disable()  # a handful of objects per press: no collector pause before a word is set
    _realtime(args.priority)
    control = socket.socket(fileno=args.control_fd)
    button = _bind_button(args.socket) if args.socket is not None else None
    listener = _Listener(control, button, bool(args.latched))
    door = _open_door(listener, args)
    try:
        listener.run(door.port if door is not None else None)
    finally:
        if door is not None:
            door.close()
        if button is not None and args.socket is not None:
            with contextlib.suppress(OSError):
                args.socket.unlink()


# -- the server's handle -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DoorSettings:
    """Where and how the listener serves its HTTP door (:mod:`backend.estop_http`)."""

    host: str
    port: int
    secret: str
    algorithm: str
    tls_cert: Path | None = None
    tls_key: Path | None = None


class EStopListenerError(RuntimeError):
    """The listener did not come up, or is gone."""


class EStopListener:
    """The server's side of the listener: spawn it, talk to it, hear its button presses.

    Args:
        directory: where the button socket goes (the data directory); None: no button socket.
        latched: whether the e-stop is latched at start (the durable latch's state).
        priority: ``SCHED_FIFO`` priority to ask for (0: the normal scheduler).
        on_event: called from the listener's reader thread with each press the listener took
            from the button socket or its HTTP door (the JSON event: ``by``, ``via``,
            ``sessions``, ``generations``, ``received_ns``, ``set_ns``).
        door: where the listener serves its HTTP door (:mod:`backend.estop_http`), or None.
    """

    def __init__(
        self,
        directory: Path | None,
        *,
        latched: bool,
        priority: int = 0,
        on_event: Callable[[dict[str, Any]], None] | None = None,
        door: DoorSettings | None = None,
    ) -> None:
        self.door = door
        self.http_port: int | None = None
        """The HTTP door's port once started (None: no door)."""
        self.socket_path = Path(directory) / SOCKET_NAME if directory is not None else None
        self.latched_at_start = latched
        self.priority = priority
        self.on_event = on_event
        self._sock: socket.socket | None = None
        self._process: subprocess.Popen[bytes] | None = None
        self._pending: dict[int, Future[dict[str, Any]]] = {}
        self._lock = threading.Lock()
        self._next_id = 0
        self._reader: threading.Thread | None = None
        self.alive = False

    def start(self) -> EStopListener:
        """Spawn the listener and wait until it is ready (blocking: well under a second).

        Raises:
            EStopListenerError: it did not come up within :data:`START_TIMEOUT_S`.
        """
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        command = [
            sys.executable,
            "-m",
            "backend.estop_listener",
            "--control-fd",
            str(theirs.fileno()),
            "--latched",
            "1" if self.latched_at_start else "0",
            "--priority",
            str(self.priority),
        ]
        if self.socket_path is not None:
            if len(os.fsencode(self.socket_path)) < 100:
                command += ["--socket", str(self.socket_path)]
            else:
                LOG.error("e-stop button socket path too long for AF_UNIX: %s", self.socket_path)
                self.socket_path = None
        env = dict(os.environ)
        if self.door is not None:
            command += ["--http-host", self.door.host, "--http-port", str(self.door.port)]
            if self.door.tls_cert is not None and self.door.tls_key is not None:
                command += [
                    "--tls-cert",
                    str(self.door.tls_cert),
                    "--tls-key",
                    str(self.door.tls_key),
                ]
            env[SECRET_ENV] = self.door.secret
            env[ALGORITHM_ENV] = self.door.algorithm
        self._process = subprocess.Popen(command, pass_fds=(theirs.fileno(),), env=env)
        theirs.close()
        ours.settimeout(START_TIMEOUT_S)
        try:
            ready = json.loads(ours.recv(MESSAGE_MAX) or b"{}")
        except (OSError, ValueError) as err:
            self._process.kill()
            raise EStopListenerError(f"the e-stop listener did not start: {err}") from err
        if ready.get("event") != "ready":
            self._process.kill()
            raise EStopListenerError("the e-stop listener did not start")
        ours.settimeout(None)
        port = ready.get("http_port")
        self.http_port = int(port) if port else None
        self._sock = ours
        self.alive = True
        self._reader = threading.Thread(target=self._read, name="estop-listener", daemon=True)
        self._reader.start()
        return self

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None

    def request(self, message: dict[str, Any], fds: Sequence[int] = ()) -> Future[dict[str, Any]]:
        """Send one message (a few µs, never blocks on the listener); its reply's future.

        Raises:
            EStopListenerError: the listener is gone.
        """
        future: Future[dict[str, Any]] = Future()
        with self._lock:
            if not self.alive or self._sock is None:
                raise EStopListenerError("the e-stop listener is not running")
            self._next_id += 1
            ident = self._next_id
            self._pending[ident] = future
        data = json.dumps(dict(message, id=ident)).encode()
        try:
            if fds:
                socket.send_fds(self._sock, [data], list(fds))
            else:
                self._sock.send(data)
        except OSError as err:
            with self._lock:
                self._pending.pop(ident, None)
            raise EStopListenerError(f"the e-stop listener is gone: {err}") from err
        return future

    def call(
        self, message: dict[str, Any], fds: Sequence[int] = (), timeout_s: float = 2.0
    ) -> dict[str, Any]:
        """Send and wait for the reply (from a thread; blocking).

        Raises:
            EStopListenerError: gone, or no reply within ``timeout_s``.
        """
        try:
            return self.request(message, fds).result(timeout_s)
        except TimeoutError as err:
            raise EStopListenerError(f"no reply from the e-stop listener in {timeout_s} s") from err

    def _read(self) -> None:
        assert self._sock is not None
        while True:
            try:
                data = self._sock.recv(MESSAGE_MAX)
            except OSError:
                data = b""
            if not data:
                break
            message = json.loads(data)
            if "event" in message:
                if self.on_event is not None:
                    try:
                        self.on_event(message)
                    except Exception:  # the reader must go on hearing presses
                        LOG.exception("e-stop listener event not handled: %s", message)
                continue
            with self._lock:
                future = self._pending.pop(int(message.get("id") or 0), None)
            if future is not None:
                future.set_result(message)
        with self._lock:
            was_alive, self.alive = self.alive, False
            pending, self._pending = self._pending, {}
        for future in pending.values():
            future.set_exception(EStopListenerError("the e-stop listener is gone"))
        if was_alive:
            LOG.error("the e-stop listener ended: presses now set the words from the server")

    def close(self, timeout_s: float = 5.0) -> None:
        """End the listener (idempotent): its socket's end makes it exit."""
        with self._lock:
            self.alive = False
            sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
        if self._process is not None:
            try:
                self._process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait(timeout_s)
        if self._reader is not None:
            self._reader.join(timeout_s)


def press_button(path: Path, label: str = "", timeout_s: float = 1.0) -> dict[str, Any]:
    """Send the button's datagram as a driver would and return the listener's answer.

    Raises:
        OSError: nobody listens at ``path``, or no answer within ``timeout_s``.
    """
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("")  # an autobound abstract address, so the listener can answer
        sock.settimeout(timeout_s)
        sock.sendto(PRESS + (b" " + label.encode() if label else b""), str(path))
        answer: dict[str, Any] = json.loads(sock.recv(MESSAGE_MAX))
        return answer


if __name__ == "__main__":
    main()
