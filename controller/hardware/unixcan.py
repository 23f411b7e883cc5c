"""``exotutor-unix``: a python-can bus that crosses processes over a Unix-domain socket.

These machines have no SocketCAN ``vcan`` (no CAN in the kernel) and python-can's
``virtual`` bus does not leave its process, so an emulated drive in a process of its own
needs a wire: this plugin, registered under python-can's ``can.interface`` entry point::

    bus = can.Bus(interface="exotutor-unix", channel="bench")

Every bus opened on the same channel, in any process of this user, sees every frame the
others send (not its own, unless ``receive_own_messages``), in order, with no network
involved. The channel names a socket in :func:`bus_dir` (or is an absolute socket path);
the first bus on a channel starts its hub (:mod:`controller.hardware.unixcan_broker`, a
standard-library script in a session of its own) which leaves when the last bus has gone.
Like ``virtual`` it has no bit timing or arbitration: a logic bus, not a timing model of a
real one. On a real installation use ``socketcan`` (or ``vcan`` where the kernel has it).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from can import BusABC, CanOperationError, Message

from controller.hardware import unixcan_broker
from controller.hardware.unixcan_broker import FRAME, MAX_BATCH

INTERFACE = "exotutor-unix"
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR = 1, 2, 4
HUB_START_TIMEOUT_S = 5.0
SEND_TIMEOUT_S = 0.02
"""How long a send waits for room in a full queue before it fails, s (as a CAN controller's
transmit queue that stays full: ``ENOBUFS``)."""


def bus_dir() -> Path:
    """Where the channels' sockets live: ``$EXOTUTOR_CAN_DIR``, else a private temp dir."""
    configured = os.environ.get("EXOTUTOR_CAN_DIR")
    path = (
        Path(configured)
        if configured
        else Path(tempfile.gettempdir()) / f"exotutor-can-{os.getuid()}"
    )
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    return path


def socket_path(channel: str) -> Path:
    """The hub socket of ``channel`` (an absolute path is used as it is)."""
    if os.path.isabs(channel):
        return Path(channel)
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in channel)
    if not safe:
        raise ValueError("exotutor-unix: the channel needs a name")
    return bus_dir() / f"{safe}.sock"


def _connect(path: Path) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        sock.connect(str(path))
    except OSError:
        sock.close()
        raise
    return sock


@contextlib.contextmanager
def _starter_lock(path: Path) -> Iterator[None]:
    """One starter of a channel's hub at a time; the lock file goes with it (a starter that
    opened it just before sees the hub up; one that comes after makes a new file, and a second
    hub on the same path would fail to bind)."""
    lock_path = f"{path}.lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                os.unlink(lock_path)


def join_hub(path: Path) -> socket.socket:
    """A connection to the hub at ``path``, starting the hub first if there is none.

    Raises:
        CanOperationError: the hub could not be started.
    """
    with contextlib.suppress(FileNotFoundError, ConnectionRefusedError):
        return _connect(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _starter_lock(path):
        with contextlib.suppress(FileNotFoundError, ConnectionRefusedError):
            return _connect(path)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # a stale socket: its hub was killed
        subprocess.Popen(
            [sys.executable, "-I", "-S", unixcan_broker.__file__, str(path)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            start_new_session=True,  # outlives its starter while other buses use it
            close_fds=True,
        )
        deadline = time.monotonic() + HUB_START_TIMEOUT_S
        while True:
            try:
                return _connect(path)
            except (FileNotFoundError, ConnectionRefusedError) as err:
                if time.monotonic() > deadline:
                    raise CanOperationError(
                        f"{INTERFACE}: no hub on {path} after {HUB_START_TIMEOUT_S} s"
                    ) from err
                time.sleep(0.005)


def encode(msg: Message) -> bytes:
    flags = (
        (FLAG_EXTENDED if msg.is_extended_id else 0)
        | (FLAG_REMOTE if msg.is_remote_frame else 0)
        | (FLAG_ERROR if msg.is_error_frame else 0)
    )
    return FRAME.pack(
        msg.timestamp or time.time(), msg.arbitration_id, flags, msg.dlc, bytes(msg.data)
    )


_ID_FLAGS = struct.Struct("<IB")
"""Arbitration id and flags, at offset 8 of a :data:`FRAME`."""
_STAMP = struct.Struct("<d")


def _check_classic(msg: Message) -> None:
    if msg.is_fd or msg.dlc > 8:
        raise CanOperationError(f"{INTERFACE}: classic CAN frames only (DLC <= 8)")


def decode(packet: bytes, channel: str) -> list[Message]:
    """The frames of one packet."""
    return [_message(fields, channel) for fields in FRAME.iter_unpack(packet)]


def _message(fields: tuple[float, int, int, int, bytes], channel: str) -> Message:
    timestamp, arbitration_id, flags, dlc, data = fields
    return Message(
        timestamp=timestamp,
        arbitration_id=arbitration_id,
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=bool(flags & FLAG_REMOTE),
        is_error_frame=bool(flags & FLAG_ERROR),
        dlc=dlc,
        data=data[:dlc],
        channel=channel,
        is_rx=True,
    )


class _InlineHub:
    """The hub of a channel inside the bus that hosts it (``UnixCanBus(hub=True)``).

    The hosting bus's own reads do the relaying (no hub process, no extra thread): a frame
    from one client reaches the host in one wake-up instead of two, and the other clients
    too. The channel lives as long as its host.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        with _starter_lock(path):
            with contextlib.suppress(FileNotFoundError, ConnectionRefusedError):
                _connect(path).close()
                raise CanOperationError(f"{INTERFACE}: {path} already has a hub")
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            self.listener.bind(str(path))
        self.listener.listen(64)
        self.clients: list[socket.socket] = []
        self._lock = threading.Lock()

    def poll(self, timeout: float | None) -> bytes | None:
        """One packet from a client (relayed to the others first), or None on timeout."""
        with self._lock:
            watched = [self.listener, *self.clients]
        ready, _, _ = select.select(watched, [], [], timeout)
        packet: bytes | None = None
        for sock in ready:
            if sock is self.listener:
                client, _ = self.listener.accept()
                with self._lock:
                    self.clients.append(client)
                continue
            data = b""
            with contextlib.suppress(OSError):
                data = sock.recv(FRAME.size * MAX_BATCH)
            if not data:
                with self._lock:
                    self.clients.remove(sock)
                sock.close()
                continue
            self.broadcast(data, sock)
            packet = data if packet is None else packet + data
        return packet

    def broadcast(self, packet: bytes, sender: socket.socket | None = None) -> None:
        with self._lock:
            clients = list(self.clients)
        for client in clients:
            if client is not sender:
                with contextlib.suppress(OSError):  # never wait for a reader (as the hub)
                    client.send(packet, socket.MSG_DONTWAIT)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.path.unlink()
        self.listener.close()
        with self._lock:
            for client in self.clients:
                client.close()
            self.clients.clear()


class UnixCanBus(BusABC):
    """One node's connection to an ``exotutor-unix`` channel (classic CAN 2.0 frames).

    Args:
        channel: the bus name (or an absolute socket path).
        receive_own_messages: also receive the frames this bus sends.
        hub: host the channel's hub in this bus (a private channel of its owner, e.g. the
            drive emulator's), instead of joining (or starting) a hub process.
        kwargs: ``bitrate`` and the other usual options are accepted and ignored.
    """

    def __init__(
        self,
        channel: Any = "exotutor",
        receive_own_messages: bool = False,
        hub: bool = False,
        **kwargs: Any,
    ) -> None:
        if not isinstance(channel, str):
            raise ValueError(f"{INTERFACE}: channel {channel!r} must be a string")
        self._path = socket_path(channel)
        self._hub = _InlineHub(self._path) if hub else None
        self._sock = None if hub else join_hub(self._path)
        self._queued: deque[Message] = deque()  # received, or own frames to hear
        self.receive_own_messages = receive_own_messages
        self.channel_info = f"{INTERFACE} channel {channel} ({self._path})"
        self._channel_name = channel
        self._reply: tuple[int, bytes] | None = None
        self._replied = 0
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)

    def arm_reply(self, trigger_id: int, msgs: list[Message] | None) -> None:
        """Send ``msgs`` the moment the next frame with ``trigger_id`` arrives, from the
        receive path itself, before that frame is decoded and handed to the listeners
        (``None``: disarm). A drive answers a SYNC within microseconds; the drive emulator
        arms its TxPDOs, computed ahead, so its answer does not wait for Python's dispatch.
        Whether it went out: :meth:`take_replied`."""
        if msgs is None:
            self._reply = None
            return
        for msg in msgs:
            _check_classic(msg)
        self._reply = (trigger_id, b"".join(encode(msg) for msg in msgs))

    def take_replied(self) -> bool:
        """True once for each armed reply that went out (see :meth:`arm_reply`)."""
        replied, self._replied = self._replied > 0, 0
        return replied

    def _answer(self, packet: bytes) -> None:
        """The armed reply, if ``packet`` holds its trigger (standard data frame)."""
        reply = self._reply
        if reply is None:
            return
        trigger, out = reply
        for offset in range(0, len(packet) - FRAME.size + 1, FRAME.size):
            arbitration_id, flags = _ID_FLAGS.unpack_from(packet, offset + 8)
            if arbitration_id == trigger and not flags:
                self._reply = None
                now = time.time()
                stamped = bytearray(out)
                for at in range(0, len(stamped), FRAME.size):
                    _STAMP.pack_into(stamped, at, now)
                self._send_raw(bytes(stamped))
                self._replied += 1
                return

    def fileno(self) -> int:
        if self._sock is None:
            raise NotImplementedError(f"{INTERFACE}: a hosting bus has no single descriptor")
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._queued:
            return self._queued.popleft(), False
        try:
            packet = self._read_packet(timeout)
        except (OSError, ValueError) as err:
            raise CanOperationError(f"{INTERFACE}: receive failed: {err}") from err
        if packet is None:
            return None, False
        first, *rest = decode(packet, self._channel_name)
        self._queued.extend(rest)
        return first, False

    def _read_packet(self, timeout: float | None) -> bytes | None:
        if self._hub is not None:
            deadline = None if timeout is None else time.monotonic() + timeout
            while True:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                packet = self._hub.poll(left)
                if packet is not None:
                    self._answer(packet)
                    return packet
                if left is not None and left <= 0.0:
                    return None
        assert self._sock is not None
        ready, _, _ = select.select([self._sock], [], [], timeout)
        if not ready:
            return None
        packet = self._sock.recv(FRAME.size * MAX_BATCH)
        if not packet:
            raise CanOperationError(f"{INTERFACE}: the hub of {self._path} has gone")
        self._answer(packet)
        return packet

    def send(self, msg: Message, timeout: float | None = None) -> None:
        self.send_many([msg])

    def send_many(self, msgs: list[Message]) -> None:
        """Frames sent back to back, in order, in one packet (one wake-up of each reader):
        a node's TxPDOs after a SYNC, or the host's heartbeat and SYNC."""
        for start in range(0, len(msgs), MAX_BATCH):
            self._send_packet(msgs[start : start + MAX_BATCH])

    def _send_packet(self, msgs: list[Message]) -> None:
        for msg in msgs:
            _check_classic(msg)
        self._send_raw(b"".join(encode(msg) for msg in msgs))

    def _send_raw(self, packet: bytes) -> None:
        if self._hub is not None:
            self._hub.broadcast(packet)
        else:
            assert self._sock is not None
            try:
                self._send_bounded(packet)
            except OSError as err:
                if err.errno in (errno.EPIPE, errno.ECONNRESET, errno.EBADF):
                    raise CanOperationError(
                        f"{INTERFACE}: the hub of {self._path} has gone"
                    ) from err
                raise CanOperationError(f"{INTERFACE}: send failed: {err}") from err
        if self.receive_own_messages:
            for own in decode(packet, self._channel_name):
                own.is_rx = False
                self._queued.append(own)

    def _send_bounded(self, packet: bytes) -> None:
        """Send without ever blocking longer than :data:`SEND_TIMEOUT_S`: a reader that has
        stopped reading (its queue full) must not stall the loop that sends, which has
        deadlines to keep and a stop to send (a blocking send held a 1 kHz loop for 100 ms
        while the drive emulator was descheduled).

        Raises:
            CanOperationError: the queue stayed full (the frame is not sent).
        """
        assert self._sock is not None
        try:
            self._sock.send(packet, socket.MSG_DONTWAIT)
            return
        except BlockingIOError:
            pass
        deadline = time.monotonic() + SEND_TIMEOUT_S
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0 or not select.select([], [self._sock], [], left)[1]:
                raise CanOperationError(
                    f"{INTERFACE}: transmit queue full for {SEND_TIMEOUT_S * 1e3:g} ms "
                    f"(nobody reads {self._path})"
                )
            try:
                self._sock.send(packet, socket.MSG_DONTWAIT)
                return
            except BlockingIOError:
                continue

    def shutdown(self) -> None:
        super().shutdown()
        if self._hub is not None:
            self._hub.close()
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.shutdown(socket.SHUT_RDWR)
            self._sock.close()


__all__ = ["INTERFACE", "UnixCanBus", "bus_dir", "socket_path"]
