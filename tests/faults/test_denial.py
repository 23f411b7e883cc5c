"""No denial of service by one account or none, against a real server on loopback.

The server runs as a clinic's does behind its TLS proxy (``EXOTUTOR_BEHIND_PROXY``, here the
test's own loopback address), so each request's ``X-Forwarded-For`` is the client address
the server throttles by: an attacker's PC and the ward's PCs are different addresses, as
they are in a hospital. Every attack is bounded in count and time.

* One account taking stream tickets in a loop is refused (429) once it holds its share;
  every other user still gets theirs (the old single pool answered 409 to everyone).
* Wrong passwords for a therapist's name from one PC hold back that PC's tries at her name,
  never her login from her own PC; the name is reported to the admins (audit row and the
  admin screen's list), not locked.
* A flood of logins under random names from one PC leaves every genuine login from
  elsewhere answered 200 (the argon2 slots are shared fairly between addresses).
"""

from __future__ import annotations

import multiprocessing
import os
import random
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from backend.accounts import TICKETS_PER_USER
from backend.devserver import PASSWORD, LiveServer, start_server, stop_server
from tests.faults.conftest import add_users

ATTACKER = "10.66.0.13"
FLOODER = "10.99.0.7"


@pytest.fixture(scope="module")
def proxied_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    server = start_server(
        Path(tmp_path_factory.mktemp("denial")), {"EXOTUTOR_BEHIND_PROXY": "127.0.0.1"}
    )
    add_users(server)
    server.add_user("nurse", "therapist")
    try:
        yield server
    finally:
        stop_server(server)


def login(base_url: str, name: str, password: str, address: str) -> httpx.Response:
    return httpx.post(
        f"{base_url}/api/auth/token",
        data={"username": name, "password": password},
        headers={"X-Forwarded-For": address},
        timeout=60,
    )


def test_one_account_taking_tickets_denies_nobody_else(proxied_server: LiveServer) -> None:
    hog = proxied_server.client("resa")
    codes = []
    started = time.monotonic()
    for _ in range(3 * TICKETS_PER_USER):  # far beyond one user's share, in a few seconds
        r = hog.post("/api/stream-tickets")
        codes.append(r.status_code)
        if r.status_code == 429:
            assert 1 <= int(r.headers["retry-after"]) <= 30
            assert "per user" in r.json()["detail"]
    assert time.monotonic() - started < 120.0
    assert codes.count(200) == TICKETS_PER_USER and set(codes) == {200, 429}, codes
    for other in ("thera", "admin"):  # everyone else gets a ticket at once
        r = proxied_server.client(other).post("/api/stream-tickets")
        assert r.status_code == 200, r.text
    # and the hog's own ticket, once used, frees its place
    assert hog.post("/api/stream-tickets").status_code == 429


def test_wrong_passwords_from_one_pc_never_lock_her_out_and_are_reported(
    proxied_server: LiveServer,
) -> None:
    base = proxied_server.base_url
    codes = [login(base, "thera", f"guess-{i}", ATTACKER).status_code for i in range(12)]
    assert 429 in codes and set(codes) <= {401, 429}, codes  # the attacker is held back
    # ... at this name, from that PC, even with the right password
    assert login(base, "thera", PASSWORD, ATTACKER).status_code == 429
    # she logs in from the ward's PC at once
    r = login(base, "thera", PASSWORD, "10.1.0.21")
    assert r.status_code == 200, r.text
    # the admins see the name under attack: an audit row and the admin screen's list
    admin = proxied_server.client("admin")
    rows = admin.get("/api/admin/audit", params={"action": "login_attack"}).json()
    row = next(r for r in rows if r["subject"] == "user thera")
    assert row["actor"] == "server" and row["details"]["failures"] >= 10
    assert row["details"]["locked"] is False and ATTACKER in row["details"]["addresses"]
    listed = admin.get("/api/admin/logins").json()["under_attack"]
    entry = next(a for a in listed if a["username"] == "thera")
    assert entry["failures"] >= 10 and entry["locked"] is False
    assert "10.1.0.21" not in entry["addresses"]  # her own right login is no failure
    # only admins read it
    assert proxied_server.client("thera").get("/api/admin/logins").status_code == 403


def random_name_flood(
    base_url: str, started: Any, total: int = 300, clients: int = 40
) -> list[int]:
    """``total`` logins under random names from one address, ``clients`` at once;
    ``started`` is set at the first answer."""
    rng = random.Random(7)
    names = [f"x{rng.randrange(10**9)}" for _ in range(total)]

    def one(name: str) -> int:
        code = login(base_url, name, "wrong-password", FLOODER).status_code
        started.set()
        return code

    with ThreadPoolExecutor(max_workers=clients) as pool:
        return list(pool.map(one, names))


def _flood_into(base_url: str, started: Any, out: Any) -> None:
    # the attacker's machine is not the server's: here it shares the CPUs, so it gets
    # the lowest priority (it still sends as fast as the server answers)
    os.nice(19)
    out.put(random_name_flood(base_url, started))


def test_a_random_name_flood_from_one_pc_leaves_genuine_logins_alone(
    proxied_server: LiveServer,
) -> None:
    base = proxied_server.base_url
    ctx = multiprocessing.get_context("spawn")
    results = ctx.Queue()
    flooding = ctx.Event()
    flood = ctx.Process(target=_flood_into, args=(base, flooding, results))
    started = time.monotonic()
    flood.start()
    genuine: list[tuple[str, int]] = []
    details: list[str] = []
    during: list[bool] = []
    assert flooding.wait(90), "the flood did not start"
    for i in range(8):
        name = ("thera", "nurse", "resa", "admin")[i % 4]
        during.append(flood.is_alive())
        r = login(base, name, PASSWORD, f"10.1.0.{30 + i}")
        genuine.append((name, r.status_code))
        if r.status_code != 200:
            details.append(r.text)
        time.sleep(0.1)
    codes = results.get(timeout=180)
    flood.join(30)
    assert time.monotonic() - started < 240.0
    assert during[0], "the flood was over before the genuine logins were tried"
    assert len(codes) == 300 and set(codes) <= {401, 429}, sorted(set(codes))
    assert 429 in codes  # the flooding PC is held back
    assert [c for _, c in genuine] == [200] * 8, (genuine, details)


def figures() -> None:
    """The attacks' figures against a fresh server (``python -m tests.faults.test_denial``);
    ``SERVER_TREE=/path/to/old/checkout`` runs the server from that tree's code instead:
    the before."""
    import tempfile

    env = {"EXOTUTOR_BEHIND_PROXY": "127.0.0.1"}
    if os.environ.get("SERVER_TREE"):
        env["PYTHONPATH"] = os.environ["SERVER_TREE"]
    server = start_server(Path(tempfile.mkdtemp()), env)
    try:
        add_users(server)
        server.add_user("nurse", "therapist")
        hog = server.client("resa")
        started = time.monotonic()
        codes = [hog.post("/api/stream-tickets").status_code for _ in range(10_050)]
        took = time.monotonic() - started
        others = [
            server.client(n).post("/api/stream-tickets").status_code for n in ("thera", "admin")
        ]
        print(
            f"tickets: resa asked 10050 in {took:.1f} s: {codes.count(200)} x 200, "
            f"{len(codes) - codes.count(200)} refused; then thera, admin: {others}"
        )
        wrong = [login(server.base_url, "thera", f"g{i}", ATTACKER).status_code for i in range(12)]
        own = login(server.base_url, "thera", PASSWORD, "10.1.0.21").status_code
        print(f"lockout: 12 wrong for thera from {ATTACKER}: {wrong}; hers from 10.1.0.21: {own}")
        ctx = multiprocessing.get_context("spawn")
        results, flooding = ctx.Queue(), ctx.Event()
        flood = ctx.Process(target=_flood_into, args=(server.base_url, flooding, results))
        flood.start()
        flooding.wait(90)
        genuine, during = [], 0
        for i in range(8):
            during += flood.is_alive()
            name = ("thera", "nurse", "resa", "admin")[i % 4]
            genuine.append(login(server.base_url, name, PASSWORD, f"10.1.0.{30 + i}").status_code)
            time.sleep(0.1)
        flood_codes = results.get(timeout=300)
        flood.join(30)
        print(
            f"flood: 300 random names from {FLOODER}: {flood_codes.count(401)} x 401, "
            f"{flood_codes.count(429)} x 429; 8 genuine logins ({during} sent during it): {genuine}"
        )
    finally:
        stop_server(server)


if __name__ == "__main__":
    figures()
