"""Telemetry fan-out: N WebSocket clients at 50 Hz while a session's loop runs at 200 Hz.

A real server (``exotutor serve``, SQLite, simulator) runs one MPC session; real WebSocket
clients (``websockets``, asyncio, in this process) read its telemetry for ``duration_s``
and send a heartbeat every second. Reported per client count:

* loop deadline misses (from the session's live status, over the window),
* frames per second per client (the slowest and the median client),
* end-to-end latency p50/p99: receive time minus the frame's ``sent_at`` (server clock,
  same machine),

against the baseline of one client measured in the same run (ratios ``latency_p99_vs_1``
and ``rate_vs_1``).
"""

from __future__ import annotations

import asyncio
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from websockets.asyncio.client import connect

from backend.devserver import LiveServer, start_server, stop_server

RATE_HZ = 50


async def _client(url: str, duration_s: float) -> tuple[int, list[float]]:
    frames = 0
    latencies: list[float] = []
    async with connect(url, max_size=2**24) as ws:
        end = time.monotonic() + duration_s
        next_beat = time.monotonic()
        while (left := end - time.monotonic()) > 0:
            if time.monotonic() >= next_beat:
                await ws.send(json.dumps({"type": "heartbeat"}))
                next_beat += 1.0
            try:
                message = await asyncio.wait_for(ws.recv(), timeout=min(left, 1.0))
            except TimeoutError:
                continue
            now = time.time()
            data = json.loads(message)
            batch = data.get("frames", [data] if "joints" in data else [])
            frames += len(batch)
            latencies += [now - f["sent_at"] for f in batch]
    return frames, latencies


async def _fan_out(url: str, clients: int, duration_s: float) -> list[tuple[int, list[float]]]:
    return await asyncio.gather(*(_client(url, duration_s) for _ in range(clients)))


def _window(server: LiveServer, session_id: int, clients: int, duration_s: float) -> dict[str, Any]:
    api = server.client("bench")
    url = (
        f"{server.ws_url}/ws/sessions/{session_id}/telemetry?token={server.token('bench')}"
        f"&rate_hz={RATE_HZ}"
    )
    before = api.get(f"/api/sessions/{session_id}").json()["live"]
    results = asyncio.run(_fan_out(url, clients, duration_s))
    after = api.get(f"/api/sessions/{session_id}").json()["live"]
    rates = [n / duration_s for n, _ in results]
    latencies = np.array([x for _, lat in results for x in lat]) * 1e3
    ticks = after["tick"] - before["tick"]
    return {
        "clients": clients,
        "loop_ticks": ticks,
        "loop_misses": after["misses"] - before["misses"],
        "rate_min_hz": min(rates),
        "rate_median_hz": statistics.median(rates),
        "latency_p50_ms": float(np.percentile(latencies, 50)),
        "latency_p99_ms": float(np.percentile(latencies, 99)),
    }


def bench_websocket(duration_s: float = 5.0, clients: int = 10) -> dict[str, Any]:
    """The fan-out table (one client, then ``clients``) with ratios against one client."""
    with tempfile.TemporaryDirectory() as tmp:
        server = start_server(Path(tmp), {"EXOTUTOR_VISER_ENABLED": "false"})
        try:
            server.add_user("bench", "therapist")
            api = server.client("bench")
            patient = api.post("/api/patients", json={"code": "BENCH1", "height_m": 1.77})
            patient.raise_for_status()
            body = {"patient_id": patient.json()["id"], "controller": {"kind": "mpc"}}
            session = api.post("/api/sessions", json={**body, "duration_s": 600.0})
            session.raise_for_status()
            sid = session.json()["id"]
            api.post(f"/api/sessions/{sid}/start").raise_for_status()
            time.sleep(1.0)
            baseline = _window(server, sid, 1, duration_s)
            loaded = _window(server, sid, clients, duration_s)
            api.post(f"/api/sessions/{sid}/stop")
        finally:
            stop_server(server)
    out: dict[str, Any] = {}
    for row in (baseline, loaded):
        n = row["clients"]
        for key, value in row.items():
            if key != "clients":
                out[f"{n}_clients.{key}"] = value
    out["latency_p99_vs_1"] = loaded["latency_p99_ms"] / baseline["latency_p99_ms"]
    out["rate_vs_1"] = loaded["rate_min_hz"] / baseline["rate_min_hz"]
    return out


def print_table(result: dict[str, Any]) -> None:
    """The fan-out as a table: one row per client count, then the ratios."""
    counts = sorted({int(k.split("_")[0]) for k in result if k[0].isdigit()})
    print(
        f"{'clients':>7} {'loop misses':>13} {'min Hz':>7} {'median Hz':>9} "
        f"{'p50 ms':>7} {'p99 ms':>7}"
    )
    for n in counts:
        r = {k.split(".", 1)[1]: v for k, v in result.items() if k.startswith(f"{n}_clients.")}
        misses = f"{r['loop_misses']}/{r['loop_ticks']}"
        print(
            f"{n:>7} {misses:>13} {r['rate_min_hz']:>7.1f} {r['rate_median_hz']:>9.1f} "
            f"{r['latency_p50_ms']:>7.2f} {r['latency_p99_ms']:>7.2f}"
        )
    print(
        f"p99 latency vs 1 client: x{result['latency_p99_vs_1']:.2f}; "
        f"slowest rate vs 1 client: x{result['rate_vs_1']:.2f}"
    )


if __name__ == "__main__":
    print_table(bench_websocket())
