"""The e-stop sent on to the other servers of one database, after this server's own loops
have stopped, and what each of them answered: never silently.

The global e-stop stops every server's loops; a device's e-stop is sent to the server the
device is wired to (:mod:`backend.fleet`). The press goes to the peer's own e-stop route
(``POST /api/estop``, ``POST /api/devices/{id}/estop``) with a token of the presser's,
signed with the key the servers share and valid for :data:`TOKEN_S` (a button's press has no
token of its own; the e-stop routes check the signature only). The request carries
:data:`FORWARDED_HEADER`, naming the sender, and a server does not forward a press that
came so (no echo between peers). Each peer gets at most ``Settings.peer_timeout_s`` (and
:data:`GRACE_S`); the requests run on threads of their own, never the web server's.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import urllib.error
import urllib.request
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from backend.fleet import Fleet, Peer
from backend.security import Principal, issue_token

LOG = logging.getLogger(__name__)
FORWARDED_HEADER = "X-Exotutor-Forwarded-By"
GRACE_S = 0.25
"""Beyond the peer timeout, how long a reply waits for a peer's answer that is on its way."""
TOKEN_S = 60.0
"""Lifetime of the token a forwarded press carries."""
_SENDERS = ThreadPoolExecutor(max_workers=8, thread_name_prefix="estop-forward")
_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))
"""Straight to the peer: a machine's ``HTTP(S)_PROXY`` is for the outside world, and an
e-stop must not wait on (or be refused by) a web proxy between two wards."""


def press_token(secret: str, principal: Principal) -> str:
    """A short-lived token of the presser, for the peers' e-stop routes."""
    return issue_token(
        secret,
        principal.user_id,
        principal.username,
        principal.role,
        TOKEN_S,
        principal.token_version,
    )


def send(peer: Peer, path: str, token: str, origin: str, timeout_s: float) -> dict[str, Any]:
    """POST one press to ``peer`` and say what came of it (blocking; never raises)."""
    out: dict[str, Any] = {"reached": False, "url": peer.url}
    if peer.url is None:
        out["error"] = "the server never registered (not started since it was named)"
        return out
    request = urllib.request.Request(
        peer.url + path,
        data=b"",
        method="POST",
        headers={"Authorization": f"Bearer {token}", FORWARDED_HEADER: origin},
    )
    try:
        with _OPENER.open(request, timeout=timeout_s) as response:
            reply = json.loads(response.read() or b"{}")
    except urllib.error.HTTPError as err:
        detail = err.read()[:300].decode("utf-8", "replace")
        hint = " (do the servers share EXOTUTOR_SECRET_KEY?)" if err.code == 401 else ""
        out["error"] = f"it answered {err.code}: {detail}{hint}"
        return out
    except (urllib.error.URLError, OSError, ValueError) as err:
        reason = getattr(err, "reason", err)
        out["error"] = f"not reached within {timeout_s:g} s: {reason}"
        return out
    out.update(
        reached=True,
        latched=reply.get("latched"),
        sessions=reply.get("sessions", []),
        ticks=reply.get("ticks", {}),
        acknowledged=reply.get("acknowledged", {}),
    )
    return out


async def forward(
    fleet: Fleet, peers: list[Peer], path: str, secret: str, principal: Principal
) -> dict[str, dict[str, Any]]:
    """Send the press to every one of ``peers`` at once; per peer's name, what it answered
    (``reached``, and its ``sessions``/``acknowledged``, or the ``error``). A peer not
    reached is logged as an error."""
    if not peers:
        return {}
    token = press_token(secret, principal)
    loop = asyncio.get_running_loop()

    async def one(peer: Peer) -> dict[str, Any]:
        sent = loop.run_in_executor(_SENDERS, send, peer, path, token, fleet.name, fleet.timeout_s)
        try:  # a peer answering byte by byte holds its thread, never the reply
            return await asyncio.wait_for(sent, fleet.timeout_s + GRACE_S)
        except TimeoutError:
            limit = fleet.timeout_s + GRACE_S
            return {"reached": False, "url": peer.url, "error": f"no answer within {limit:g} s"}

    replies = await asyncio.gather(*(one(p) for p in peers))
    out = {}
    for peer, reply in zip(peers, replies, strict=True):
        age = fleet.age_s(peer)
        reply["heartbeat_age_s"] = None if age is None else round(age, 1)
        if not reply["reached"]:
            LOG.error("e-stop not forwarded to server %s: %s", peer.described(), reply["error"])
        out[peer.name] = reply
    return out


def not_reached(results: dict[str, dict[str, Any]]) -> list[str]:
    """The servers of ``results`` that did not take the press, by name."""
    return sorted(name for name, reply in results.items() if not reply["reached"])


def forward_in_background(
    fleet: Fleet, secret: str, by: str, on_missed: Callable[[dict[str, dict[str, Any]]], None]
) -> None:
    """A press this server took without a reply to carry the peers' answers (the button,
    the listener's door): sent on from a thread; ``on_missed(results)`` is called where a
    peer was not reached (the caller audits it)."""
    peers = fleet.peers()
    if not peers:
        return
    principal = Principal(0, by, "therapist")

    def run() -> None:
        results = asyncio.run(forward(fleet, peers, "/api/estop", secret, principal))
        missed = {name: r for name, r in results.items() if not r["reached"]}
        if missed:
            on_missed(results)

    threading.Thread(target=run, name="estop-forward-button", daemon=True).start()
