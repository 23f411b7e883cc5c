"""One live session per patient and per device: concurrent HTTP starts against a real server,
so the check is shown atomic (exactly one of two simultaneous starts is admitted)."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.backend.conftest import (
    LiveServer,
    new_patient,
    new_session,
    start_server,
    stop_server,
)


def _start_together(server: LiveServer, session_ids: list[int]) -> list[httpx.Response]:
    """POST every start at the same moment, each on its own client (own connection)."""
    clients = [server.client("thera") for _ in session_ids]
    barrier = threading.Barrier(len(session_ids))
    answers: list[httpx.Response | None] = [None] * len(session_ids)

    def start(i: int) -> None:
        barrier.wait()
        answers[i] = clients[i].post(f"/api/sessions/{session_ids[i]}/start")

    threads = [threading.Thread(target=start, args=(i,)) for i in range(len(session_ids))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60.0)
    assert all(a is not None for a in answers)
    return [a for a in answers if a is not None]


def _stop_all(api: httpx.Client, session_ids: list[int]) -> None:
    for sid in session_ids:
        api.post(f"/api/sessions/{sid}/stop")


def test_two_simultaneous_starts_for_one_patient_admit_one(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    patient = new_patient(api)
    ids = [int(new_session(api, patient)["id"]) for _ in range(2)]
    try:
        answers = _start_together(live_server, ids)
        codes = sorted(a.status_code for a in answers)
        assert codes == [200, 409], [a.text for a in answers]
        admitted = ids[[a.status_code for a in answers].index(200)]
        refused = next(a for a in answers if a.status_code == 409).json()["detail"]
        assert f"patient {patient}" in refused and f"session {admitted}" in refused, refused
        loser = ids[1 - ids.index(admitted)]
        assert api.get(f"/api/sessions/{loser}").json()["state"] == "created"
        # once the first has ended, the patient may walk again
        _stop_all(api, [admitted])
        again = api.post(f"/api/sessions/{loser}/start")
        assert again.status_code == 200, again.text
    finally:
        _stop_all(api, ids)


def test_the_simulator_device_is_shared_by_different_patients(live_server: LiveServer) -> None:
    api = live_server.client("thera")
    ids = [int(new_session(api, new_patient(api))["id"]) for _ in range(2)]
    try:
        answers = _start_together(live_server, ids)
        assert [a.status_code for a in answers] == [200, 200], [a.text for a in answers]
    finally:
        _stop_all(api, ids)


@pytest.fixture(scope="module")
def can_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    env = {
        "EXOTUTOR_PLANT": "can-emulator",
        "EXOTUTOR_CAN_CHANNEL": f"adm-{uuid.uuid4().hex[:8]}",
        "EXOTUTOR_VISER_ENABLED": "false",
    }
    server = start_server(Path(tmp_path_factory.mktemp("admission")), env)
    server.add_user("thera", "therapist")
    try:
        yield server
    finally:
        stop_server(server)


def test_one_device_that_moves_drives_admits_one_of_two_simultaneous_starts(
    can_server: LiveServer,
) -> None:
    api = can_server.client("thera")
    ids = [int(new_session(api, new_patient(api))["id"]) for _ in range(3)]
    try:
        answers = _start_together(can_server, ids)
        codes = [a.status_code for a in answers]
        assert sorted(codes) == [200, 409, 409], [a.text for a in answers]
        admitted = ids[codes.index(200)]
        for answer in answers:
            if answer.status_code == 409:
                detail = answer.json()["detail"]
                assert "device 'default' is busy" in detail and f"session {admitted}" in detail
    finally:
        _stop_all(api, ids)
