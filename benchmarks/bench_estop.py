"""E-stop latency against a real server, idle, under a login flood, and with the database
locked by another process.

For each condition, with one session running: the e-stop is pressed ``presses`` times
(``POST /api/estop``, then a reset) and two figures are kept:

* **reply**: the HTTP round trip (the latch is fsynced before the reply leaves);
* **acknowledged**: the share of presses whose reply names the loop's tick of zero torque
  (the loop acted on its shared-memory word within the reply's 50 ms wait; the torque
  itself is zero from the loop's next tick whatever the reply does).

The flood is 300 wrong-password logins from 40 clients in another process (as an attacker's
machine); the lock is ``BEGIN IMMEDIATE`` on the SQLite file held by another thread's
connection. Ratios are against the idle figures measured in the same run.
"""

from __future__ import annotations

import multiprocessing
import sqlite3
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from backend.devserver import LiveServer, start_server, stop_server
from sessions.db import SQLITE_FILENAME
from tests.backend.conftest import new_patient, new_session, start_running
from tests.faults.test_attacks import _flood_into


def _press(server: LiveServer, presses: int, keep_going: Callable[[], bool]) -> dict[str, float]:
    api = server.client("thera")
    sid = int(new_session(api, new_patient(api), duration_s=600.0)["id"])
    start_running(api, sid)
    replies: list[float] = []
    acknowledged = 0
    try:
        for _ in range(presses):
            if not keep_going():
                break
            t0 = time.perf_counter()
            r = api.post("/api/estop")
            replies.append(time.perf_counter() - t0)
            acknowledged += isinstance(r.json()["ticks"].get(str(sid)), int)
            api.post("/api/estop/reset")
            time.sleep(0.05)
    finally:
        api.post(f"/api/sessions/{sid}/stop")
    return {
        "presses": float(len(replies)),
        "reply_p50_ms": 1e3 * statistics.median(replies),
        "reply_p99_ms": 1e3 * statistics.quantiles(replies, n=100)[98]
        if len(replies) > 1
        else 1e3 * replies[0],
        "acknowledged_share": acknowledged / max(1, len(replies)),
    }


def bench_estop(presses: int = 40) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        server = start_server(Path(tmp))
        for name, role in (("thera", "therapist"),):
            server.add_user(name, role)
        try:
            out: dict[str, Any] = {}
            idle = _press(server, presses, lambda: True)
            out.update({f"idle_{k}": v for k, v in idle.items()})

            ctx = multiprocessing.get_context("spawn")
            codes: Any = ctx.Queue()
            flood = ctx.Process(target=_flood_into, args=(server.base_url, codes))
            flood.start()
            time.sleep(1.0)
            flooded = _press(server, presses, flood.is_alive)
            statuses = codes.get(timeout=180)
            flood.join(30)
            out.update({f"flood_{k}": v for k, v in flooded.items()})
            out["flood_logins_5xx"] = float(sum(1 for c in statuses if c >= 500))
            out["flood_logins_429"] = float(sum(1 for c in statuses if c == 429))

            db_file = Path(tmp) / "data" / SQLITE_FILENAME
            release = threading.Event()

            def hold() -> None:
                conn = sqlite3.connect(db_file, timeout=30, isolation_level=None)
                conn.execute("BEGIN IMMEDIATE")
                release.wait(30.0)
                conn.execute("ROLLBACK")
                conn.close()

            api = server.client("thera")
            sid = int(new_session(api, new_patient(api), duration_s=600.0)["id"])
            start_running(api, sid)  # before the lock: starting writes to the store
            holder = threading.Thread(target=hold)
            holder.start()
            time.sleep(0.2)
            locked: list[float] = []
            for _ in range(min(presses, 10)):
                t0 = time.perf_counter()
                api.post("/api/estop")
                locked.append(time.perf_counter() - t0)
            release.set()
            holder.join()
            api.post("/api/estop/reset")
            api.post(f"/api/sessions/{sid}/stop")
            out["db_locked_reply_p50_ms"] = 1e3 * statistics.median(locked)
            out["db_locked_reply_max_ms"] = 1e3 * max(locked)
            base = max(out["idle_reply_p99_ms"], 1e-3)
            out["flood_reply_p99_vs_idle"] = out["flood_reply_p99_ms"] / base
            out["db_locked_reply_max_vs_idle_p99"] = out["db_locked_reply_max_ms"] / base
            return out
        finally:
            stop_server(server)


if __name__ == "__main__":
    for key, value in bench_estop().items():
        print(f"  {key:<40} {value:>12.4g}")
