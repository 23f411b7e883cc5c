"""The hub of an ``exotutor-unix`` CAN bus: relays every frame to every other connected bus.

A CAN bus is a broadcast medium; across processes on one machine without SocketCAN's
``vcan`` (docs/hardware.md), this process plays the wire. It listens on one Unix-domain
``SOCK_SEQPACKET`` socket (reliable, ordered, message boundaries kept, no network), and
forwards each packet (one to :data:`MAX_BATCH` frames, :data:`FRAME` below, e.g. a drive's
TxPDOs after one SYNC) to every client but its sender, in the order it received them. It imports the standard library only, and is run as a script
(``python unixcan_broker.py PATH``) so it starts in tens of milliseconds.

It exits, removing its socket, once its last client has left (after :data:`LINGER_S`, so a
client that reconnects at once finds it), or if no client ever comes.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import socket
import struct
import sys
import time

FRAME = struct.Struct("<dIBB2x8s")
"""One frame on the wire: timestamp (s), arbitration id, flags, DLC, data (8 bytes)."""
MAX_BATCH = 16
"""Frames one packet may carry (the frames one node sends at once: one wake-up per packet)."""
HUB_NICE = -10
"""Where allowed (root, CAP_SYS_NICE): the bus's relay runs ahead of ordinary work, as a wire
does not wait for the host's other processes; elsewhere it keeps the default."""
LINGER_S = 1.0
"""How long the hub outlives its last client (or waits for a first one: 5 x this)."""


def serve(path: str, linger_s: float = LINGER_S) -> None:
    """Relay frames between the clients of the socket at ``path`` until none is left."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(path)
    listener.listen(64)
    listener.setblocking(False)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ)
    clients: list[socket.socket] = []
    idle_since = time.monotonic()
    patience = 5.0 * linger_s
    named = True
    try:
        while True:
            events = sel.select(timeout=linger_s / 4.0)
            for key, _ in events:
                sock = key.fileobj
                assert isinstance(sock, socket.socket)
                if sock is listener:
                    with contextlib.suppress(BlockingIOError):
                        client, _ = listener.accept()
                        client.setblocking(True)
                        clients.append(client)
                        sel.register(client, selectors.EVENT_READ)
                    continue
                try:
                    packet = sock.recv(FRAME.size * MAX_BATCH)
                except OSError:
                    packet = b""
                if not packet:
                    sel.unregister(sock)
                    clients.remove(sock)
                    sock.close()
                    continue
                for other in clients:
                    if other is not sock:
                        # never wait for a reader: a node that does not read loses frames
                        # (as a full receive FIFO would), the bus goes on
                        with contextlib.suppress(OSError):
                            other.send(packet, socket.MSG_DONTWAIT)
            if clients:
                idle_since = time.monotonic()
                patience = linger_s
            elif time.monotonic() - idle_since > patience:
                if not named:
                    return
                # Unlink first (a newcomer now starts a hub of its own), then serve whoever
                # connected meanwhile until they leave too.
                with contextlib.suppress(OSError):
                    os.unlink(path)
                named = False
                with contextlib.suppress(BlockingIOError):
                    while True:
                        client, _ = listener.accept()
                        client.setblocking(True)
                        clients.append(client)
                        sel.register(client, selectors.EVENT_READ)
                if not clients:
                    return
    finally:
        if named:
            with contextlib.suppress(OSError):
                os.unlink(path)
        listener.close()
        for client in clients:
            client.close()


def raise_priority(nice: int = HUB_NICE) -> bool:
    """Lower our nice value to ``nice`` if the system allows it; whether it did."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except (OSError, AttributeError):
        return False
    return True


if __name__ == "__main__":
    raise_priority()
    serve(sys.argv[1])
