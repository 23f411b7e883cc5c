"""E-stop latency against a real server, per kind of load: from the press's arrival to the
loops' e-stop word, and to the loop's acknowledgement.

One real server (``exotutor serve``, SQLite, the simulated leg at 200 Hz) runs one MPC
session. For each load, ``presses`` e-stops (alternately ``POST /api/estop`` on the web
server and at the e-stop listener's own door, ``<load>/door`` in the table; then a reset, at random
moments of the loop's tick) are made from a process of their own, and three times kept per
press, all on ``CLOCK_MONOTONIC`` (one clock for every process of the machine):

* **word**: from the moment the client sends the request (the upper bound of its arrival at
  the server: loopback delivers in microseconds) to the moment the e-stop listener had set
  every loop's word (the reply's ``set_ns``);
* **ack**: from the same moment to the loop's acknowledgement of that word (the reply's
  ``acknowledged[session].at_ns``): zero torque from that tick. A press whose loop did not
  acknowledge within the reply's wait (50 ms) counts as *late* and its ack time as missing;
* **reply**: the HTTP round trip.

Loads (each in processes of their own, so the figures are the server's, not this
benchmark's GIL): ``idle``; ``weights`` (10 ``PATCH …/weights`` a second, as a slider
dragged, plus a second screen's socket); ``logins`` (300-login floods of wrong passwords
from 40 clients, back to back); ``weights+logins`` (both: the issue's target, p99 ≤ 20 ms and
max ≤ 50 ms to the acknowledgement); ``pdfs`` (four clients downloading the clinical and
technical PDFs of finished sessions without pause); ``sockets`` (100 telemetry sockets at
50 Hz). The button row presses through the listener's datagram socket instead (word only:
the button's answer carries no acknowledgement). The 1-minute load average is kept per row.

Run: ``python -m benchmarks --only estop`` (``--estop-presses 200``, the default).
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing
import os
import queue
import random
import statistics
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx

from backend.devserver import LiveServer, start_server, stop_server
from backend.estop_listener import SOCKET_NAME, press_button
from tests.backend.conftest import new_patient, new_session, start_running
from tests.faults.test_attacks import login_flood

DOORS = ("server", "door")
"""Where a press is sent: the web server's REST route, or the e-stop listener's own door."""
LOADS = ("idle", "weights", "logins", "weights+logins", "pdfs", "sockets")
WEIGHTS_HZ = 10.0
SOCKETS = 100
PDF_CLIENTS = 4
TARGET_P99_MS = 20.0
TARGET_MAX_MS = 50.0


def _quantiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    p99 = (
        statistics.quantiles(values, n=100, method="inclusive")[98]
        if len(values) > 1
        else values[0]
    )
    return {"p50": statistics.median(values), "p99": p99, "max": max(values)}


def _presses(base_url: str, token: str, sid: int, presses: int, out: Any) -> None:
    """The presses, in a process of their own, alternating the two doors a page has: the web
    server's ``POST /api/estop`` and the e-stop listener's own (``direct_url``, the token as
    the body, as the dashboard sends it); their times (ms) into ``out``, per door."""
    rng = random.Random(sid)
    figures = {door: {"word": [], "ack": [], "reply": [], "late": 0, "wrong": 0} for door in DOORS}
    headers = {"Authorization": f"Bearer {token}"}
    with (
        httpx.Client(base_url=base_url, headers=headers, timeout=60) as api,
        httpx.Client(timeout=60) as direct,
    ):
        url = api.get("/api/estop").json().get("direct_url")  # both connections open first
        if url:
            direct.options(url)
        for i in range(presses):
            door = DOORS[i % 2] if url else "server"
            times: dict[str, Any] = figures[door]
            sent = time.monotonic_ns()
            if door == "server":
                r = api.post("/api/estop")
            else:
                r = direct.post(url, content=token, headers={"Content-Type": "text/plain"})
            times["reply"].append((time.monotonic_ns() - sent) / 1e6)
            body = r.json()
            if body.get("set_ns"):
                times["word"].append((int(body["set_ns"]) - sent) / 1e6)
            acked = body.get("acknowledged", {}).get(str(sid))
            if acked is None:
                times["late"] += 1
            else:
                times["ack"].append((int(acked["at_ns"]) - sent) / 1e6)
                times["wrong"] += acked["estop"] is not True
            api.post("/api/estop/reset")
            time.sleep(rng.uniform(0.03, 0.09))  # a random moment of the next tick
    out.put(figures)


def _button(path: Path, presses: int, base_url: str, token: str, out: Any) -> None:
    """Presses through the datagram socket (a hardware button's driver), reset by REST."""
    word: list[float] = []
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=base_url, headers=headers, timeout=60) as api:
        for _ in range(presses):
            sent = time.monotonic_ns()
            answer = press_button(path, "bench")
            word.append((int(answer["set_ns"]) - sent) / 1e6)
            time.sleep(0.02)
            api.post("/api/estop/reset")
            time.sleep(0.03)
    out.put({"word": word, "ack": [], "reply": [], "late": 0, "wrong": 0})


def _weights(base_url: str, token: str, sid: int, stop: Any) -> None:
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=base_url, headers=headers, timeout=60) as api:
        base = api.get(f"/api/sessions/{sid}").json()
        alpha, beta = float(base["alpha"]), float(base["beta"])
        i = 0
        next_at = time.monotonic()
        while not stop.is_set():
            scale = 1.0 + 0.05 * (i % 5)
            api.patch(f"/api/sessions/{sid}/weights", json={"alpha": alpha * scale, "beta": beta})
            i += 1
            next_at += 1.0 / WEIGHTS_HZ
            stop.wait(max(0.0, next_at - time.monotonic()))


def _floods(base_url: str, stop: Any) -> None:
    while not stop.is_set():
        login_flood(base_url)


def _pdfs(base_url: str, token: str, sids: list[int], stop: Any) -> None:
    headers = {"Authorization": f"Bearer {token}"}

    def client(k: int) -> None:
        with httpx.Client(base_url=base_url, headers=headers, timeout=120) as api:
            i = k
            while not stop.is_set():
                kind = ("report.pdf", "report-technical.pdf")[i % 2]
                api.get(f"/api/sessions/{sids[i % len(sids)]}/{kind}")
                i += 1

    threads = [threading.Thread(target=client, args=(k,)) for k in range(PDF_CLIENTS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


async def _socket(url: str, stop: Any) -> None:
    from websockets.asyncio.client import connect

    async with connect(url, max_size=2**24) as ws:
        next_beat = 0.0
        while not stop.is_set():
            if time.monotonic() >= next_beat:
                await ws.send('{"type": "heartbeat"}')
                next_beat = time.monotonic() + 1.0
            try:
                await asyncio.wait_for(ws.recv(), timeout=0.5)
            except TimeoutError:
                continue


def _sockets(url: str, clients: int, stop: Any) -> None:
    async def run() -> None:
        await asyncio.gather(*(_socket(url, stop) for _ in range(clients)))

    asyncio.run(run())


@contextmanager
def _load(kind: str, server: LiveServer, sid: int, finished: list[int]) -> Iterator[None]:
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    token = server.token("bench")
    url = f"{server.ws_url}/ws/sessions/{sid}/telemetry?token={token}&rate_hz=50"
    targets: list[tuple[Callable[..., None], tuple[Any, ...]]] = []
    if "weights" in kind:
        targets.append((_weights, (server.base_url, server.token("thera"), sid, stop)))
        targets.append((_sockets, (url + "&control=false", 1, stop)))  # the second screen
    if "logins" in kind:
        targets.append((_floods, (server.base_url, stop)))
    if kind == "pdfs":
        targets.append((_pdfs, (server.base_url, token, finished, stop)))
    if kind == "sockets":
        targets.append((_sockets, (url + "&control=false", SOCKETS, stop)))
    children = [ctx.Process(target=f, args=a, daemon=True) for f, a in targets]
    for child in children:
        child.start()
    if children:
        time.sleep(3.0)  # under way: the children import, connect, then load
    try:
        yield
    finally:
        stop.set()
        for child in children:
            child.join(30)
            if child.is_alive():
                child.terminate()
                child.join(5)


def _row(times: dict[str, Any], load_before: float) -> dict[str, float]:
    row: dict[str, float] = {"presses": float(len(times["word"]))}
    for name in ("word", "ack", "reply"):
        for q, v in _quantiles(times[name]).items():
            row[f"{name}_{q}_ms"] = v
    row["late_acks"] = float(times["late"])
    row["wrong_value_acks"] = float(times["wrong"])
    row["loadavg_1min"] = max(load_before, os.getloadavg()[0])
    return row


def _measure(target: Callable[..., None], args: tuple[Any, ...]) -> dict[str, Any]:
    ctx = multiprocessing.get_context("spawn")
    out: Any = ctx.Queue()
    presser = ctx.Process(target=target, args=(*args, out), daemon=True)
    presser.start()
    deadline = time.monotonic() + 1800.0
    while True:
        try:
            times: dict[str, Any] = out.get(timeout=1.0)
            break
        except queue.Empty as err:
            if not presser.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"no figures from the presser ({presser.exitcode})") from err
    presser.join(30)
    return times


def bench_estop(presses: int = 200, loads: tuple[str, ...] = LOADS) -> dict[str, Any]:
    """``{"<load>.<figure>": value}`` for every load of :data:`LOADS`, and ``button.*``."""
    with tempfile.TemporaryDirectory() as tmp:
        server = start_server(
            Path(tmp),
            {"EXOTUTOR_VISER_ENABLED": "false", "EXOTUTOR_MAX_SOCKETS_PER_USER": "200"},
        )
        try:
            for name, role in (("thera", "therapist"), ("bench", "therapist")):
                server.add_user(name, role)
            api = server.client("thera")
            patient = new_patient(api)
            finished = []
            for _ in range(2):  # finished sessions for the PDF load (one live session per
                # patient: each its own, as they run at once)
                done = int(new_session(api, new_patient(api), duration_s=5.0)["id"])
                start_running(api, done)
                finished.append(done)
            time.sleep(6.0)
            sid = int(new_session(api, patient, duration_s=3600.0)["id"])
            start_running(api, sid)
            out: dict[str, Any] = {}
            token = server.token("bench")
            for kind in loads:
                with _load(kind, server, sid, finished):
                    before = os.getloadavg()[0]
                    per_door = _measure(_presses, (server.base_url, token, sid, presses))
                for door, times in per_door.items():
                    name = kind if door == "server" else f"{kind}/{door}"
                    if times["reply"]:
                        out.update({f"{name}.{k}": v for k, v in _row(times, before).items()})
            path = Path(server.env["EXOTUTOR_DATA_DIR"]) / SOCKET_NAME
            before = os.getloadavg()[0]
            times = _measure(_button, (path, min(presses, 100), server.base_url, token))
            out.update({f"button.{k}": v for k, v in _row(times, before).items()})
            target = "weights+logins/door"  # the dashboard's e-stop path
            if f"{target}.ack_p99_ms" in out:
                out["target_met"] = (
                    "yes"
                    if out[f"{target}.ack_p99_ms"] <= TARGET_P99_MS
                    and out[f"{target}.ack_max_ms"] <= TARGET_MAX_MS
                    and out[f"{target}.late_acks"] == 0
                    else "no"
                )
            api.post(f"/api/sessions/{sid}/stop")
            return out
        finally:
            stop_server(server)


def print_table(result: dict[str, Any]) -> None:
    """One line per load: word / ack p50, p99, max (ms), late acks, load average."""
    rows = sorted({key.split(".")[0] for key in result if "." in key}, key=_order)
    print(
        f"  {'load':<16}{'presses':>8}{'word p50':>10}{'p99':>7}{'max':>7}"
        f"{'ack p50':>9}{'p99':>7}{'max':>7}{'late':>6}{'load avg':>10}"
    )
    for name in rows:
        r = {k.split(".", 1)[1]: v for k, v in result.items() if k.startswith(f"{name}.")}
        print(
            f"  {name:<16}{r['presses']:>8.0f}{r['word_p50_ms']:>10.2f}{r['word_p99_ms']:>7.2f}"
            f"{r['word_max_ms']:>7.2f}{r['ack_p50_ms']:>9.2f}{r['ack_p99_ms']:>7.2f}"
            f"{r['ack_max_ms']:>7.2f}{r['late_acks']:>6.0f}{r['loadavg_1min']:>10.2f}"
        )
    if "target_met" in result:
        print(
            f"  target (weights+logins at the listener's door: ack p99 ≤ {TARGET_P99_MS:g} ms, max ≤ "
            f"{TARGET_MAX_MS:g} ms, none late): {result['target_met']}"
        )


def _order(name: str) -> tuple[int, str]:
    load = name.split("/", 1)[0]
    return (LOADS.index(load) if load in LOADS else len(LOADS), name)


if __name__ == "__main__":
    print_table(bench_estop())
