"""The real-time loop on the CAN emulator, idle and while a real server is busy, in one table.

**Idle**: ``benchmark_loop`` (a 200 Hz fixed-impedance session in its loop process, under
SCHED_FIFO 50 where allowed as the server runs it, the drive emulated in its own process on
``exotutor-unix``) with nothing else of ours running,
and e-stop presses against an idle server. **Under load**, the same loop run while, on the
same machine, a real server (``exotutor serve``, SQLite, its own session running on the
simulator) streams that session to ``clients`` WebSocket clients at 50 Hz, renders the PDF
report of a finished session every 0.5 s, takes a flood of 300 wrong-password logins from
40 clients in another process, and is e-stopped (``POST /api/estop``, then a reset)
meanwhile. Every client (sockets, logins, e-stop presses) runs in a process of its own, so a
reply time is the server's, not the GIL of the benchmark that measures it.

Reported per condition: the loop's misses (ticks whose work ran past the next deadline),
lateness p50/p99/max, its safety state at the end, the e-stop reply p50/p99 and the share
of presses the loop acknowledged within the reply, and the server session's own misses.
The loop under test runs beside the server, not inside it, because the server's API does
not expose the lateness histogram; its own session's misses are in the last column.
Ratios are against the idle figures of the same run.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from backend.devserver import LiveServer, start_server, stop_server
from benchmarks.bench_websocket import RATE_HZ, _fan_out
from controller.bench.loop import benchmark_loop
from tests.backend.conftest import new_patient, new_session, start_running
from tests.faults.test_attacks import _flood_into

RATE = 200.0
REALTIME_PRIORITY = 50
REPORT_EVERY_S = 0.5
COLUMNS = (
    ("ticks", "ticks", "{:.0f}"),
    ("misses", "misses", "{:.0f}"),
    ("miss_pct", "miss %", "{:.2f}"),
    ("lateness_p50_us", "p50 µs", "{:.0f}"),
    ("lateness_p99_us", "p99 µs", "{:.0f}"),
    ("lateness_max_us", "max µs", "{:.0f}"),
    ("safety_state", "safety", "{}"),
    ("estop_p50_ms", "e-stop p50 ms", "{:.1f}"),
    ("estop_p99_ms", "e-stop p99 ms", "{:.1f}"),
    ("estop_server_p50_ms", "handler p50 ms", "{:.1f}"),
    ("estop_acknowledged", "acked", "{:.2f}"),
    ("server_misses", "server misses", "{:.0f}"),
)


def _loop_row(duration_s: float) -> dict[str, Any]:
    # SCHED_FIFO 50 where allowed, as the server runs a session's loop (loop_realtime_priority)
    r = benchmark_loop(RATE, duration_s, "can-emulator", realtime_priority=REALTIME_PRIORITY)
    return {
        "ticks": float(r["ticks"]),
        "misses": float(r["misses"]),
        "miss_pct": 100.0 * r["misses"] / max(1, r["ticks"]),
        "lateness_p50_us": r["lateness_p50_us"],
        "lateness_p99_us": r["lateness_p99_us"],
        "lateness_max_us": r["lateness_max_us"],
        "safety_state": r["safety_state"],
    }


def _presses(api: httpx.Client, presses: int, keep_going: Callable[[], bool]) -> dict[str, float]:
    """E-stop and reset ``presses`` times (while ``keep_going``): reply times, acknowledged.

    ``estop_server_p50_ms`` is the handler's own time (the reply's ``Server-Timing``), so the
    rest of a reply's time is the queue in front of it: the event loop, the socket, the OS.
    """
    replies: list[float] = []
    handler: list[float] = []
    acknowledged = 0
    for _ in range(presses):
        if not keep_going():
            break
        t0 = time.perf_counter()
        r = api.post("/api/estop")
        replies.append(time.perf_counter() - t0)
        handler += _server_timing_s(r.headers.get("server-timing", ""))
        acknowledged += any(isinstance(t, int) for t in r.json().get("ticks", {}).values())
        api.post("/api/estop/reset")
        time.sleep(0.1)
    if not replies:
        return {"estop_p50_ms": float("nan"), "estop_p99_ms": float("nan")}
    p99 = statistics.quantiles(replies, n=100)[98] if len(replies) > 1 else replies[0]
    return {
        "estop_p50_ms": 1e3 * statistics.median(replies),
        "estop_p99_ms": 1e3 * p99,
        "estop_server_p50_ms": 1e3 * statistics.median(handler) if handler else float("nan"),
        "estop_server_max_ms": 1e3 * max(handler) if handler else float("nan"),
        "estop_acknowledged": acknowledged / len(replies),
    }


def _server_timing_s(header: str) -> list[float]:
    """The ``dur`` of the ``estop`` entry of a ``Server-Timing`` header, in seconds."""
    for entry in header.split(","):
        name, *params = (part.strip() for part in entry.split(";"))
        if name == "estop":
            for param in params:
                if param.startswith("dur="):
                    return [float(param[4:]) / 1e3]
    return []


def _presses_into(base_url: str, token: str, presses: int, stop: Any, out: Any) -> None:
    """:func:`_presses` in a process of its own: the client's reply times are the server's,
    not this benchmark's GIL shared with the socket clients."""
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=base_url, headers=headers, timeout=60) as api:
        out.put(_presses(api, presses, lambda: not stop.is_set()))


def _sockets_into(url: str, clients: int, duration_s: float, out: Any) -> None:
    """The WebSocket clients in a process of their own (one asyncio loop)."""
    streams = asyncio.run(_fan_out(url, clients, duration_s))
    out.put([n for n, _ in streams])


def _live(api: httpx.Client, sid: int) -> dict[str, Any]:
    live: dict[str, Any] = api.get(f"/api/sessions/{sid}").json()["live"]
    return live


def _under_load(
    server: LiveServer, sid: int, report_sid: int, duration_s: float, clients: int, presses: int
) -> dict[str, Any]:
    api = server.client("bench")
    url = (
        f"{server.ws_url}/ws/sessions/{sid}/telemetry?token={server.token('bench')}"
        f"&rate_hz={RATE_HZ}"
    )
    stop = threading.Event()
    out: dict[str, Any] = {}

    def reports() -> None:
        client = server.client("bench")
        n = 0
        while not stop.is_set():
            client.get(f"/api/sessions/{report_sid}/report.pdf").raise_for_status()
            n += 1
            stop.wait(REPORT_EVERY_S)
        out["reports"] = n

    ctx = multiprocessing.get_context("spawn")
    codes: Any = ctx.Queue()
    streams: Any = ctx.Queue()
    pressed: Any = ctx.Queue()
    stop_pressing = ctx.Event()
    children = [
        ctx.Process(target=_flood_into, args=(server.base_url, codes), daemon=True),
        ctx.Process(
            target=_sockets_into, args=(url, clients, duration_s + 4.0, streams), daemon=True
        ),
        ctx.Process(
            target=_presses_into,
            args=(server.base_url, server.token("bench"), presses, stop_pressing, pressed),
            daemon=True,
        ),
    ]
    report_thread = threading.Thread(target=reports, daemon=True)
    before = _live(api, sid)
    for child in children:
        child.start()
    report_thread.start()
    time.sleep(2.0)  # the load is under way (the children import first)
    row = _loop_row(duration_s)
    stop.set()
    stop_pressing.set()
    report_thread.join(120.0)
    row.update(pressed.get(timeout=120))
    frames = streams.get(timeout=120)
    logins = codes.get(timeout=180)
    for child in children:
        child.join(30)
    after = _live(api, sid)
    row["server_misses"] = float(after["misses"] - before["misses"])
    row["reports_rendered"] = float(out.get("reports", 0))
    row["frames_per_client"] = float(statistics.median(frames or [0]))
    row["logins"] = float(len(logins))
    row["logins_5xx"] = float(sum(1 for c in logins if c >= 500))
    return row


def bench_load(duration_s: float = 20.0, clients: int = 10, presses: int = 30) -> dict[str, Any]:
    """``{"idle.<key>", "load.<key>", "<key> load/idle"}`` for the keys of :data:`COLUMNS`."""
    idle = _loop_row(duration_s)
    with tempfile.TemporaryDirectory() as tmp:
        server = start_server(Path(tmp), {"EXOTUTOR_VISER_ENABLED": "false"})
        try:
            server.add_user("bench", "therapist")
            api = server.client("bench")
            done = int(new_session(api, new_patient(api), duration_s=600.0)["id"])
            start_running(api, done)
            time.sleep(3.0)  # a few steps to report on
            api.post(f"/api/sessions/{done}/stop").raise_for_status()
            sid = int(new_session(api, new_patient(api), duration_s=600.0)["id"])
            start_running(api, sid)
            time.sleep(1.0)
            before = _live(api, sid)
            window = time.monotonic()
            idle.update(_presses(api, presses, lambda: time.monotonic() - window < duration_s))
            idle["server_misses"] = float(_live(api, sid)["misses"] - before["misses"])
            load = _under_load(server, sid, done, duration_s, clients, presses)
            api.post(f"/api/sessions/{sid}/stop")
        finally:
            stop_server(server)
    out: dict[str, Any] = {}
    for name, row in (("idle", idle), ("load", load)):
        out.update({f"{name}.{k}": v for k, v in row.items()})
    for key in ("lateness_p99_us", "estop_p99_ms"):
        out[f"{key} load/idle"] = load[key] / max(idle[key], 1e-9)
    out["clients"] = clients
    out["duration_s"] = duration_s
    return out


def print_table(result: dict[str, Any]) -> None:
    """Idle and loaded side by side, one row each."""
    print(
        f"loop at {RATE:g} Hz on the CAN emulator, {result['duration_s']:g} s per condition; "
        f"load = {result['clients']} sockets at {RATE_HZ} Hz + report.pdf + login flood + e-stops"
    )
    widths = [max(len(title), 7) for _, title, _ in COLUMNS]
    print(f"{'':>6} " + " ".join(f"{t:>{w}}" for (_, t, _), w in zip(COLUMNS, widths, strict=True)))
    for name in ("idle", "load"):
        cells = []
        for (key, _, fmt), w in zip(COLUMNS, widths, strict=True):
            value = result.get(f"{name}.{key}", float("nan"))
            cells.append(f"{fmt.format(value):>{w}}")
        print(f"{name:>6} " + " ".join(cells))
    print(
        f"under load: {result.get('load.reports_rendered', 0):.0f} reports rendered, "
        f"{result.get('load.logins', 0):.0f} logins ({result.get('load.logins_5xx', 0):.0f} 5xx), "
        f"{result.get('load.frames_per_client', 0):.0f} frames per client; p99 lateness "
        f"x{result['lateness_p99_us load/idle']:.2f}, e-stop p99 x{result['estop_p99_ms load/idle']:.2f}"
    )


if __name__ == "__main__":
    print_table(bench_load())
