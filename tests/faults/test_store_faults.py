"""A store fault is not a server fault: with the database unavailable mid-session the server
stays up, health and the e-stop answer, requests that need the store get 503 (never another
5xx), the health's ``store`` object (what the dashboard's banner reads) says so while it
lasts and clears when the store is back, and the session's frames are accounted for.

Each fault is made for real against a real ``exotutor serve`` with a running session:

* the SQLite file made immutable (``chattr +i``: a disk remounted read-only stands in);
* the data directory a small tmpfs that fills up (a full disk);
* another process holding SQLite's write lock past the busy timeout;
* PostgreSQL stopped for 10 s and started again.

``chattr`` and ``mount`` need root: elsewhere those tests skip, saying so. An immutable file
is never left behind (``chattr -i`` in a ``finally``), a tmpfs never left mounted.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sqlite3
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from backend.devserver import LiveServer, start_server, stop_server
from sessions.db import SQLITE_FILENAME
from tests.faults.conftest import (
    add_users,
    new_patient,
    new_session,
    reset_estop,
    start_running,
    torque_rows,
)
from tests.postgres import PostgresServer

FAULT_S = 8.0
"""How long each fault lasts (longer than SQLite's 5 s busy timeout)."""
JOURNAL = f"{SQLITE_FILENAME}-journal"
RECOVER_S = 20.0
"""Gross bound for the store to be seen available again once the fault ends."""


def _need_root(what: str) -> None:
    if os.geteuid() != 0:
        pytest.skip(f"{what} needs root (this run is uid {os.geteuid()})")


def _patient(code: str) -> dict[str, object]:
    """A new patient with notes long enough that storing it needs a new page of the file."""
    return {
        "code": code,
        "birth_year": 1960,
        "height_m": 1.7,
        "mass_kg": 70.0,
        "affected_side": "left",
        "notes": "n" * 2000,
    }


# -- what the server answers while the fault lasts -------------------------------------------


@dataclass
class Probes:
    """Threads that keep asking the server while a fault lasts, one client each, and keep
    every answer: health (anonymous), the e-stop's state, and a request that needs the store
    (a new patient)."""

    server: LiveServer
    codes: dict[str, Counter[int | str]] = field(default_factory=dict)
    store_seen: list[tuple[float, dict]] = field(default_factory=list)
    """(time.monotonic(), the health's store object) of every health answer."""
    server_died: list[int] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _threads: list[threading.Thread] = field(default_factory=list)

    def _loop(self, name: str, ask: Callable[[httpx.Client], httpx.Response], user: str | None):
        counts = self.codes.setdefault(name, Counter())
        with self.server.client(user) as client:
            while not self._stop.is_set():
                if self.server.process.poll() is not None:
                    self.server_died.append(int(self.server.process.returncode))
                    return
                try:
                    r = ask(client)
                except httpx.HTTPError as err:  # a dropped connection is an answer too
                    counts[type(err).__name__] += 1
                else:
                    counts[r.status_code] += 1
                    if name == "health" and r.status_code == 200:
                        self.store_seen.append((time.monotonic(), r.json()["store"]))
                self._stop.wait(0.1)

    def start(self) -> Probes:
        asks: dict[str, tuple[Callable[[httpx.Client], httpx.Response], str | None]] = {
            "health": (lambda c: c.get("/api/health"), None),
            "estop": (lambda c: c.get("/api/estop"), "thera"),
            "store": (
                lambda c: c.post("/api/patients", json=_patient(f"F{time.monotonic_ns()}")),
                "thera",
            ),
        }
        for user in {u for _, u in asks.values() if u}:
            self.server.token(user)  # logged in before the fault: a login needs the store
        for name, (ask, user) in asks.items():
            thread = threading.Thread(target=self._loop, args=(name, ask, user), daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(30)


def _health(server: LiveServer) -> dict:
    try:
        r = httpx.get(f"{server.base_url}/api/health", timeout=10)
    except httpx.TransportError as err:
        code = server.process.poll()
        raise AssertionError(f"the server does not answer (exit code {code}): {err}") from err
    assert r.status_code == 200, r.text
    return r.json()


def _wait_store(server: LiveServer, available: bool, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert server.process.poll() is None, f"the server died: {server.process.returncode}"
        store = _health(server)["store"]
        if store["available"] is available:
            return store
        time.sleep(0.1)
    raise AssertionError(f"store not available={available} after {timeout_s} s: {store}")


def assert_frames_kept(api: httpx.Client, session_id: int, ticks_run: int) -> None:
    """After the store is back and the session stopped: every tick the loop ran is stored.

    ``ticks_run``: the loop's tick just before the stop (the session ran at least that far).
    The stored frames are read back (their ticks); a tick missing from 0 to the last one run
    is a frame lost: none may be, and none counted as dropped (the loop's spool held them
    while the store was down, on disk the spool had allocated ahead).
    """
    ticks = sorted({tick for tick, _ in torque_rows(api, session_id)})
    assert ticks, "no frame stored"
    missing = (max(ticks[-1], ticks_run) + 1) - len(ticks)
    body = api.get(f"/api/sessions/{session_id}").json()
    assert body["recorded_frames"] >= len(ticks), body
    assert missing == 0 and body["dropped_frames"] == 0, (
        f"{missing} of the {max(ticks[-1], ticks_run) + 1} ticks run are not stored "
        f"(dropped_frames = {body['dropped_frames']})"
    )


def _press_and_try_reset(api: httpx.Client) -> None:
    """The e-stop during the fault: the press answers and latches (memory and the latch
    file: no store); the reset checks who asks in the store, so it may be refused with 503,
    the latch holding (the safe side), until the store is back."""
    r = api.post("/api/estop")
    assert r.status_code == 200, r.text
    assert r.json()["latched"] is True
    r = api.post("/api/estop/reset")
    assert r.status_code in (200, 503), r.text


def _run_fault(
    server: LiveServer, begin: Callable[[], None], end: Callable[[], None], fault_s: float
) -> None:
    """A running session; the fault for ``fault_s`` while the probes ask; then the checks."""
    api = server.client("thera")
    sid = int(new_session(api, new_patient(api), duration_s=120.0)["id"])
    start_running(api, sid)
    time.sleep(1.0)
    probes = Probes(server).start()
    try:
        begin()
        try:
            faulted = _wait_store(server, False, timeout_s=fault_s + 6.0)
            seen_from = time.monotonic()
            assert faulted["since"] and faulted["reason"], faulted
            _press_and_try_reset(api)
            remaining = fault_s - 1.0
            time.sleep(max(0.0, remaining))
        finally:
            seen_to = time.monotonic()
            end()
        _wait_store(server, True, timeout_s=RECOVER_S)
        time.sleep(0.5)
    finally:
        probes.stop()
    assert not probes.server_died, f"the server died (exit {probes.server_died[0]})"
    assert server.process.poll() is None
    for name, counts in probes.codes.items():
        bad = {code: n for code, n in counts.items() if code not in (200, 201, 503)}
        assert not bad, f"{name}: answers other than 200/201/503: {dict(counts)}"
    assert probes.codes["health"][503] == 0 and probes.codes["estop"][503] == 0, probes.codes
    assert probes.codes["store"][503] >= 1, probes.codes  # the store was needed, and refused
    if api.get("/api/estop").json()["latched"]:
        reset_estop(api)
    # once seen, the fault is said on every health answer until it ends: no flapping banner
    during = [store for t, store in probes.store_seen if seen_from <= t <= seen_to]
    assert during and not any(store["available"] for store in during), during
    assert probes.store_seen[-1][1]["available"], probes.store_seen[-1]  # and cleared after
    r = api.post("/api/patients", json=_patient("AFTER1"))
    assert r.status_code == 201, r.text  # the store takes writes again
    ran = int(api.get(f"/api/sessions/{sid}").json()["live"]["tick"])
    assert api.post(f"/api/sessions/{sid}/stop").status_code == 200
    assert_frames_kept(api, sid, ran)
    assert server.process.poll() is None


def _detail_of_503(server: LiveServer) -> None:
    """A write that needs the store, answered while the fault lasts: 503, and the words.

    A patient with long notes needs a new page of the file (on a full disk a small write may
    still fit in pages the file holds: it is then stored, rightly); three tries at most."""
    api = server.client("thera")
    for attempt in range(3):
        r = api.post("/api/patients", json=_patient(f"DURING{attempt}"))
        if r.status_code != 201:
            break
    assert r.status_code == 503, r.text
    assert r.json()["detail"].startswith("the database is unavailable: "), r.text
    assert r.json()["detail"].endswith("; nothing was changed"), r.text
    assert int(r.headers["Retry-After"]) > 0


# -- the faults ------------------------------------------------------------------------------


@pytest.fixture
def sqlite_server(tmp_path: Path) -> Iterator[LiveServer]:
    server = add_users(start_server(tmp_path, {"EXOTUTOR_VISER_ENABLED": "false"}))
    try:
        yield server
    finally:
        stop_server(server)


def _chattr(flag: str, paths: list[Path]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["chattr", flag, *map(str, paths)], capture_output=True, text=True, timeout=30
    )


def test_the_database_made_immutable_mid_session(sqlite_server: LiveServer) -> None:
    _need_root("chattr +i")
    if shutil.which("chattr") is None:
        pytest.skip("no chattr on this machine")
    server = sqlite_server
    data = Path(server.env["EXOTUTOR_DATA_DIR"])
    probe = data / "chattr-probe"
    probe.write_text("x")
    made = _chattr("+i", [probe])
    _chattr("-i", [probe])
    probe.unlink()
    if made.returncode != 0:
        pytest.skip(f"the data directory's file system has no immutable flag: {made.stderr}")
    frozen: list[Path] = []

    def begin() -> None:
        # the database's files: no -wal and no -shm, the rollback journal maps nothing
        frozen.extend(sorted(data.glob(f"{SQLITE_FILENAME}*")))
        names = {p.name for p in frozen}
        assert SQLITE_FILENAME in names and names <= {SQLITE_FILENAME, JOURNAL}, names
        done = _chattr("+i", frozen)
        assert done.returncode == 0, done.stderr

    def end() -> None:
        _detail_of_503(server)
        _chattr("-i", sorted(data.glob(f"{SQLITE_FILENAME}*")))

    try:
        _run_fault(server, begin, end, FAULT_S)
    finally:
        _chattr("-i", sorted(data.glob(f"{SQLITE_FILENAME}*")))  # never left behind


@contextlib.contextmanager
def _small_tmpfs(directory: Path, size: str) -> Iterator[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(directory)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.strip()}")
    try:
        yield directory
    finally:
        subprocess.run(["umount", "-l", str(directory)], capture_output=True, timeout=30)


def test_a_full_disk_mid_session(tmp_path: Path) -> None:
    _need_root("mount -t tmpfs")
    with _small_tmpfs(tmp_path / "data", "16m") as data:
        server = add_users(start_server(tmp_path, {"EXOTUTOR_VISER_ENABLED": "false"}))
        filler = data / "filler"
        try:

            def begin() -> None:
                with contextlib.suppress(OSError), filler.open("wb") as out:
                    while True:  # until the disk is full (ENOSPC)
                        out.write(b"\0" * 65536)
                        out.flush()

            def end() -> None:
                _detail_of_503(server)
                filler.unlink(missing_ok=True)

            _run_fault(server, begin, end, FAULT_S)
        finally:
            stop_server(server)


def test_another_process_holding_the_write_lock(sqlite_server: LiveServer) -> None:
    server = sqlite_server
    db_file = Path(server.env["EXOTUTOR_DATA_DIR"]) / SQLITE_FILENAME
    locked = threading.Event()
    release = threading.Event()
    errors: list[BaseException] = []

    def hold_the_write_lock() -> None:  # a stuck job in another process, holding it 8 s
        try:
            conn = sqlite3.connect(db_file, timeout=30, isolation_level=None)
            conn.execute("BEGIN IMMEDIATE")
            locked.set()
            release.wait(FAULT_S + 10.0)
            conn.execute("ROLLBACK")
            conn.close()
        except BaseException as err:  # shown by the test, not lost in the thread
            errors.append(err)
            locked.set()

    holder = threading.Thread(target=hold_the_write_lock, daemon=True)

    def begin() -> None:
        holder.start()
        assert locked.wait(30) and not errors, errors

    def end() -> None:
        _detail_of_503(server)
        release.set()
        holder.join(30)

    try:
        _run_fault(server, begin, end, FAULT_S)
    finally:
        release.set()
    assert not errors, errors


def test_postgresql_stopped_for_10_s_mid_session(
    postgres_server: PostgresServer, tmp_path: Path
) -> None:
    env = {
        "EXOTUTOR_DATABASE_URL": postgres_server.migrated_database(),
        "EXOTUTOR_VISER_ENABLED": "false",
    }
    server = add_users(start_server(tmp_path, env))
    try:

        def end() -> None:
            _detail_of_503(server)
            postgres_server.resume()

        _run_fault(server, postgres_server.halt, end, 10.0)
    finally:
        postgres_server.resume()  # the next tests need it (idempotent)
        stop_server(server)
