"""A session's loop process that dies is a safety event, an error in the log, an audit record,
the socket's last word and the session's end reason: a crash never reads as a normal end.

A real server (its own processes, SQLite, sockets); the loop process is found under the server
in ``/proc`` and killed from outside, as the kernel (or a person) would: SIGKILL, and a plain
exit with a status of its own (``_exit(7)`` called in it through gdb, where gdb may attach).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import pypdf
import pytest

from backend.runtime import LoopDeath
from backend.vocabulary import browser_vocabulary
from controller.runtime.alarms import EVENT_ACTIONS, EVENT_PRIORITY, EVENT_WORDS, event_sentence
from sessions.formatting import format_number
from tests.backend.conftest import (
    LiveServer,
    new_patient,
    new_session,
    start_running,
    start_server,
    stop_server,
)
from tests.backend.wsclient import open_socket, telemetry_url
from tests.paths import REPO

ENV = {"EXOTUTOR_VISER_ENABLED": "false", "EXOTUTOR_STANDBY_LOOP": "false"}
"""No standby loop: the only loop process under the server is the session's."""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    live = start_server(Path(tmp_path_factory.mktemp("loop-death")), ENV)
    try:
        live.add_user("death-thera", "therapist")
        live.add_user("death-admin", "admin")
        yield live
    finally:
        stop_server(live)


def _spawned_children(pid: int) -> dict[int, int]:
    """The server's ``multiprocessing`` children: pid -> start time (clock ticks since boot)."""
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    found = {}
    for child in (int(p) for p in out.split()):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ")
            stat = Path(f"/proc/{child}/stat").read_text()
        except FileNotFoundError:
            continue
        if b"multiprocessing" in cmdline and b"resource_tracker" not in cmdline:
            found[child] = int(stat.rsplit(")", 1)[1].split()[19])
    return found


def _start_and_find_loop(server: LiveServer, api: httpx.Client) -> tuple[int, int]:
    """A running session and its loop process: the first process the server spawned for it
    (the step estimates' workers come later, at the end of the first step)."""
    before = set(_spawned_children(server.process.pid))
    sid = int(new_session(api, new_patient(api), duration_s=600.0)["id"])
    start_running(api, sid)
    new = {p: t for p, t in _spawned_children(server.process.pid).items() if p not in before}
    assert new, "no loop process found under the server"
    return sid, min(new, key=lambda p: (new[p], p))


def _wait_ended(api: httpx.Client, sid: int, timeout_s: float = 30.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        body = api.get(f"/api/sessions/{sid}").json()
        if body["state"] not in ("starting", "running", "paused"):
            return body
        time.sleep(0.05)
    raise AssertionError(f"session {sid} did not end within {timeout_s} s")


def _end_message(ws: Any, timeout_s: float = 30.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        data = json.loads(ws.recv(timeout=left))
        if data.get("type") == "end":
            return dict(data)
    raise AssertionError("the socket sent no end message")


def _audit(server: LiveServer, sid: int, timeout_s: float = 10.0) -> list[dict[str, Any]]:
    admin = server.client("death-admin")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = admin.get("/api/admin/audit", params={"session": sid, "action": "loop_died"})
        assert r.status_code == 200, r.text
        if r.json():
            return list(r.json())
        time.sleep(0.1)
    raise AssertionError(f"no loop_died audit record for session {sid}")


def _check_death(
    server: LiveServer, sid: int, pid: int, end: dict[str, Any], cause: str, **how: object
) -> None:
    """Everything a death must leave: the socket's cause, the state and its reason, the
    safety event, the audit record, the log line."""
    sentence = event_sentence("loop_died", None, None, None, cause, format_number)
    assert sentence == f"the control program of this session stopped unexpectedly ({cause})"
    assert end["cause"]["kind"] == "loop_died" and end["cause"]["pid"] == pid
    assert end["cause"]["cause"] == cause and end["cause"]["sentence"] == sentence
    assert {k: end["cause"][k] for k in how} == how
    assert sentence in end["detail"]
    api = server.client("death-thera")
    session = _wait_ended(api, sid)
    assert session["state"] == "interrupted", session
    assert session["end_reason"] == sentence
    report = api.get(f"/api/sessions/{sid}/report.json").json()
    events = [e for e in report["safety_events"] if e["kind"] == "loop_died"]
    assert len(events) == 1, report["safety_events"]
    assert events[0]["message"] == cause and events[0]["t_s"] > 0.0
    assert report["session"]["recorded_frames"] > 0  # what ran before the death is kept
    summary = json.dumps(api.get(f"/api/sessions/{sid}/summary").json())
    assert sentence in summary  # the session's events, in the vocabulary's words
    pdf = api.get(f"/api/sessions/{sid}/report.pdf")
    assert pdf.status_code == 200, pdf.text
    text = " ".join(
        " ".join(page.extract_text().split())
        for page in pypdf.PdfReader(io.BytesIO(pdf.content)).pages
    )
    assert f"interrupted ({cause})" in text, text[:3000]
    assert EVENT_WORDS["loop_died"] in text  # the event table (and the robot stopped)
    assert "1 of which stopped the robot" in text, text[text.find("Safety") :][:400]
    (record,) = _audit(server, sid)
    assert record["actor"] == "server" and record["subject"] == f"session {sid}"
    assert record["details"]["pid"] == pid and record["details"]["cause"] == cause
    lines = [ln for ln in server.log().splitlines() if f"session {sid}: the loop process" in ln]
    assert lines, server.log()[-3000:]
    # (the server's own loggers print no level name: LOG.error, backend/runtime.py)
    assert f"(pid {pid}) died ({cause})" in lines[0] and "interrupted" in lines[0]


def test_a_sigkilled_loop_is_an_event_a_log_line_an_audit_record_and_the_cause(
    server: LiveServer,
) -> None:
    api = server.client("death-thera")
    sid, pid = _start_and_find_loop(server, api)
    token = server.token("death-thera")
    with open_socket(telemetry_url(server, sid, token)) as ws:
        ws.recv(timeout=30)  # the telemetry flows
        os.kill(pid, signal.SIGKILL)
        end = _end_message(ws)
    _check_death(server, sid, pid, end, "signal SIGKILL", signal="SIGKILL", exit_code=None)
    words = api.get("/api/presets").json()["vocabulary"]["events"]["loop_died"]
    assert words["priority"] == EVENT_PRIORITY["loop_died"] == "high"
    assert words["action"] == EVENT_ACTIONS["loop_died"]


def _gdb_exit(pid: int, status: int) -> bool:
    """Make ``pid`` call ``_exit(status)``; whether it is gone (False: gdb cannot attach here).
    gdb may report an internal error as the last threads vanish under it: the process's end,
    not gdb's words, says whether it worked."""
    gdb = shutil.which("gdb")
    if gdb is None:
        return False
    quiet = [
        "-iex",
        "maint set internal-error corefile no",
        "-iex",
        "maint set internal-error quit yes",
    ]
    subprocess.run(
        [gdb, "-p", str(pid), "-batch", "-nx", *quiet, "-ex", f"call (void)_exit({status})"],
        capture_output=True,
        cwd=tempfile.gettempdir(),  # (no core file of gdb's own in the checkout, ever)
        timeout=120,
    )
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            if Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False


def test_a_loop_that_exits_by_itself_gives_its_exit_code(server: LiveServer) -> None:
    api = server.client("death-thera")
    sid, pid = _start_and_find_loop(server, api)
    token = server.token("death-thera")
    with open_socket(telemetry_url(server, sid, token)) as ws:
        ws.recv(timeout=30)
        if not _gdb_exit(pid, 7):
            api.post(f"/api/sessions/{sid}/stop")
            pytest.skip("gdb cannot attach to a process here (no ptrace)")
        end = _end_message(ws)
    _check_death(server, sid, pid, end, "exit code 7", signal=None, exit_code=7)


def test_a_death_reads_as_its_signal_or_its_exit_code() -> None:
    killed = LoopDeath.of(41, -signal.SIGKILL, 2.5)
    assert (killed.signal, killed.exit_code, killed.cause) == ("SIGKILL", None, "signal SIGKILL")
    crashed = LoopDeath.of(41, 1, 2.5)
    assert (crashed.signal, crashed.exit_code, crashed.cause) == (None, 1, "exit code 1")
    assert LoopDeath.of(41, -200, 0.0).cause == "signal 200"  # no name: its number
    assert LoopDeath.of(41, None, 0.0).cause == "exit code unknown"
    details = killed.as_dict()
    assert json.loads(json.dumps(details)) == details  # JSON for the socket and the audit


NOTICE = """
const { setVocabulary } = await import("./vocabulary.js");
const { loopNoticeText } = await import("./loopnotice.js");
const [words, cause] = JSON.parse(process.argv[1]);
setVocabulary(words, {});
console.log(JSON.stringify([loopNoticeText(cause), loopNoticeText(null)]));
"""


def test_the_banner_says_what_happened_when_and_what_to_do(tmp_path: Path) -> None:
    """The dashboard's banner text (frontend/js/loopnotice.js), run by Node on the browser's
    vocabulary: the clinician's sentence, the screen's time of day (TZ=UTC here)."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("no Node.js to run the dashboard's module")
    for module in (REPO / "frontend" / "js").glob("*.js"):
        shutil.copy(module, tmp_path / module.name)
    (tmp_path / "package.json").write_text('{"type": "module"}')
    at = datetime(2026, 1, 5, 12, 3, 41, tzinfo=UTC)
    cause = LoopDeath(4242, None, "SIGKILL", at, 12.5).as_dict()
    done = subprocess.run(
        [node, "--input-type=module", "-e", NOTICE, json.dumps([browser_vocabulary(), cause])],
        cwd=tmp_path,
        env={**os.environ, "TZ": "UTC"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    text, normal_end = json.loads(done.stdout)
    assert text == (
        "The control program of this session stopped unexpectedly (signal SIGKILL) at "
        "12:03:41. The joints are unpowered: support the patient's leg, then start a new "
        "session."
    )
    assert normal_end == ""
