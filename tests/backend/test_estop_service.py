"""The e-stop's one door, without a server: real e-stop words, the real latch file in a
temporary directory, the real audit writer on a real SQLite store."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

from backend.estop import SENT_KEY, AuditWriter, EStopFirst, EStopLatch, EStopService, SentPress
from backend.estop_listener import press_button
from backend.security import issue_token
from controller.runtime.safety_block import SafetyBlock
from sessions.db import Database
from tests.backend.conftest import audit_actions, principal


@pytest.fixture
def service(tmp_path: Path, audit: AuditWriter) -> EStopService:
    return EStopService(EStopLatch(tmp_path / "data"), audit, ack_wait_s=0.02)


async def _loop_acting(word: SafetyBlock, tick: int) -> None:
    """What a loop does at its next tick once the word is set: acknowledge it."""
    while not word.estop:
        await asyncio.sleep(0)
    word.acknowledge(word.generation, tick, True)


def test_a_press_reaches_every_attached_loop_and_reports_its_tick(
    service: EStopService, store: Database, audit: AuditWriter, tmp_path: Path
) -> None:
    ticking, starting = SafetyBlock(), SafetyBlock()
    assert service.attach(1, ticking) and service.attach(2, starting)
    thera = principal(store, "thera")

    async def press() -> object:
        acting = asyncio.ensure_future(_loop_acting(ticking, 1234))
        pressed = await service.press(thera)
        await acting
        return pressed

    pressed = asyncio.run(press())
    assert ticking.estop and starting.estop
    assert pressed.sessions == [1, 2]  # type: ignore[attr-defined]
    assert pressed.ticks == {"1": 1234, "2": "starting"}  # type: ignore[attr-defined]
    assert pressed.durable and pressed.latch.latched and pressed.latch.by == "thera"  # type: ignore[attr-defined]
    on_disk = json.loads((tmp_path / "data" / "estop-latch.json").read_text("utf-8"))
    assert on_disk["latched"] is True and on_disk["by"] == "thera"
    assert EStopLatch(tmp_path / "data").latched  # a restart comes back latched
    assert audit_actions(store, audit) == [("thera", "estop", "all sessions")]


def test_a_start_is_refused_while_latched_and_a_detached_loop_is_not_reached(
    service: EStopService, store: Database
) -> None:
    gone = SafetyBlock()
    assert service.attach(1, gone)
    service.detach(1)
    pressed = asyncio.run(service.press(principal(store, "thera")))
    assert pressed.sessions == [] and pressed.ticks == {}
    assert not gone.estop
    assert service.latched
    assert not service.attach(2, SafetyBlock())  # the start must be refused


def test_reset_clears_the_latch_and_the_words_but_only_the_latch(
    service: EStopService, store: Database, audit: AuditWriter, tmp_path: Path
) -> None:
    word = SafetyBlock()
    service.attach(7, word)
    asyncio.run(service.press(principal(store, "thera")))
    assert asyncio.run(service.reset(principal(store, "thera"))) == [7]
    assert not word.estop and not service.latched
    assert not EStopLatch(tmp_path / "data").latched
    assert service.attach(8, SafetyBlock())
    assert [a for _, a, _ in audit_actions(store, audit)] == ["estop", "estop_reset"]


def test_a_slow_disk_delays_neither_the_words_nor_the_reply(
    service: EStopService, store: Database, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    word = SafetyBlock()
    service.attach(1, word)
    disk = threading.Event()
    write = service.latch.persist

    def slow_persist() -> None:
        disk.wait(10.0)
        write()

    monkeypatch.setattr(service.latch, "persist", slow_persist)
    service.reply_wait_s = 0.01
    pressed = asyncio.run(service.press(principal(store, "thera")))
    assert word.estop and pressed.latch.latched
    assert not pressed.durable  # the reply says so; the write goes on
    disk.set()
    service.close()  # waits for the write
    assert EStopLatch(tmp_path / "data").latched


def test_a_reply_that_left_before_the_disk_is_followed_by_latch_durable(
    service: EStopService, store: Database, audit: AuditWriter, monkeypatch: pytest.MonkeyPatch
) -> None:
    service.attach(1, SafetyBlock())
    disk = threading.Event()
    write = service.latch.persist

    def slow_persist() -> None:
        disk.wait(10.0)
        write()

    monkeypatch.setattr(service.latch, "persist", slow_persist)
    service.reply_wait_s = 0.01

    async def press_then_finish_the_write() -> bool:
        pressed = await service.press(principal(store, "thera"))
        on_disk_before = service.on_disk
        disk.set()
        for _ in range(500):  # the write's done-callback runs on this event loop
            await asyncio.sleep(0.01)
            if service.on_disk:
                break
        await asyncio.sleep(0.05)
        assert not pressed.durable
        return on_disk_before

    assert asyncio.run(press_then_finish_the_write()) is False  # health shows it meanwhile
    assert service.on_disk
    assert [a for _, a, _ in audit_actions(store, audit)] == ["estop", "latch_durable"]


@pytest.fixture
def listening(service: EStopService, tmp_path: Path) -> Iterator[EStopService]:
    assert service.start_listener(tmp_path / "data")
    yield service
    service.close()


def test_the_listener_sets_every_word_and_serialises_a_start_with_a_press(
    listening: EStopService, store: Database, audit: AuditWriter
) -> None:
    ticking, starting = SafetyBlock(), SafetyBlock()
    assert listening.attach(1, ticking) and listening.attach(2, starting)

    async def press() -> object:
        acting = asyncio.ensure_future(_loop_acting(ticking, 77))
        pressed = await listening.press(principal(store, "thera"))
        await acting
        return pressed

    pressed = asyncio.run(press())
    assert pressed.via == "listener"  # type: ignore[attr-defined]
    assert ticking.estop and starting.estop
    assert pressed.ticks == {"1": 77, "2": "starting"}  # type: ignore[attr-defined]
    ack = pressed.acknowledged["1"]  # type: ignore[attr-defined]
    assert ack["tick"] == 77 and ack["estop"] is True and ack["generation"] == ticking.generation
    # set_ns: once every word is set; the loop may act on its own word before the last is set
    assert pressed.received_ns <= pressed.set_ns  # type: ignore[attr-defined]
    assert pressed.received_ns <= ack["at_ns"]  # type: ignore[attr-defined]
    late = SafetyBlock()
    assert not listening.attach(3, late)  # refused by the listener, which is latched
    assert asyncio.run(listening.reset(principal(store, "thera"))) == [1, 2]
    assert not ticking.estop and not starting.estop
    assert listening.attach(3, late)


def test_a_button_datagram_latches_every_word_and_is_persisted_and_audited(
    listening: EStopService, store: Database, audit: AuditWriter, tmp_path: Path
) -> None:
    word = SafetyBlock()
    assert listening.attach(5, word)
    path = listening.button_socket
    assert path is not None and path.parent == tmp_path / "data"
    answer = press_button(path, "bedside-2")
    assert word.estop  # set before the listener answered
    assert answer["ok"] and answer["sessions"] == [5]
    assert answer["generations"] == {"5": word.generation}
    for _ in range(500):  # the server hears of it from the listener, right after the words
        if listening.latched:
            break
        time.sleep(0.01)
    assert listening.latched and listening.state.by == "button bedside-2"
    assert audit.flush(10.0)
    listening.close()  # waits for the latch's write
    assert EStopLatch(tmp_path / "data").latched
    actions = audit_actions(store, audit)
    assert ("button bedside-2", "estop", "all sessions") in actions
    assert ("button bedside-2", "latch_durable", "all sessions") in actions


def test_only_a_press_is_taken_from_the_button_socket(listening: EStopService) -> None:
    word = SafetyBlock()
    assert listening.attach(5, word)
    path = listening.button_socket
    assert path is not None
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("")
        sock.settimeout(2.0)
        sock.sendto(b'{"op": "reset"}', str(path))
        assert json.loads(sock.recv(4096))["ok"] is False
    assert not word.estop and not listening.latched


def test_a_listener_that_is_gone_leaves_the_server_setting_the_words(
    listening: EStopService, store: Database
) -> None:
    word = SafetyBlock()
    assert listening.attach(5, word)
    assert listening.listener is not None and listening.listener.pid is not None
    os.kill(listening.listener.pid, signal.SIGKILL)
    for _ in range(200):
        if not listening.listener.alive:
            break
        time.sleep(0.01)
    pressed = asyncio.run(listening.press(principal(store, "thera")))
    assert pressed.via == "server" and word.estop and pressed.sessions == [5]


def test_a_signed_rest_press_is_sent_before_the_rest_of_the_server_runs(
    listening: EStopService, store: Database
) -> None:
    """:class:`EStopFirst` sends the press before the app it wraps is called; a forged or
    missing token goes on untouched (the route answers 401)."""
    word = SafetyBlock()
    assert listening.attach(5, word)
    secret = "a test signing key, long enough for HS256 (32+ bytes)"
    app = SimpleNamespace(
        state=SimpleNamespace(manager=SimpleNamespace(estop=listening), secret_key=secret)
    )
    seen: list[object] = []

    async def downstream(scope: dict, receive: object, send: object) -> None:
        seen.append(scope.get(SENT_KEY))

    async def request(token: str) -> None:
        headers = [(b"authorization", f"Bearer {token}".encode())] if token else []
        scope = {"type": "http", "method": "POST", "path": "/api/estop", "headers": headers}
        await EStopFirst(downstream)({**scope, "app": app}, None, None)

    asyncio.run(request(""))
    asyncio.run(
        request(
            issue_token(
                "another key, not the server's, also 32+ bytes long", 1, "eve", "therapist", 60
            )
        )
    )
    assert seen == [None, None] and not word.estop
    token = issue_token(secret, 1, "thera", "therapist", 60)
    asyncio.run(request(token))
    sent = seen[-1]
    assert isinstance(sent, SentPress) and sent.by == "thera" and sent.future is not None
    assert sent.future.result(5.0)["generations"] == {"5": word.generation}
    assert word.estop  # set by the listener before the route ran

    async def finish() -> object:
        return await listening.press(principal(store, "thera"), sent)

    pressed = asyncio.run(finish())
    assert pressed.generations == {"5": word.generation}  # type: ignore[attr-defined]
    assert pressed.via == "listener"  # type: ignore[attr-defined]


class _Transport:
    """Where the protocol would write its reply (nothing is answered in this test)."""

    def get_extra_info(self, name: str, default: object = None) -> object:
        return {"peername": ("127.0.0.1", 5000), "sockname": ("127.0.0.1", 8000)}.get(name, default)

    def is_closing(self) -> bool:
        return False

    def write(self, data: bytes) -> None:
        pass

    def pause_reading(self) -> None:
        pass

    def resume_reading(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_the_http_parser_sends_a_press_before_the_event_loop_runs_anything_for_it(
    listening: EStopService,
) -> None:
    """:mod:`backend.estop_parse`: the press leaves from ``data_received`` itself, before the
    request's task exists, so ready work queued on a busy event loop cannot delay it; a
    request to another path, or with a forged token, sends nothing."""
    import uvicorn
    from uvicorn.server import ServerState

    from backend.estop_parse import estop_first_protocol

    word = SafetyBlock()
    assert listening.attach(6, word)
    secret = "a test signing key, long enough for HS256 (32+ bytes)"
    state = SimpleNamespace(manager=SimpleNamespace(estop=listening), secret_key=secret)
    protocol_class = estop_first_protocol(state)
    assert protocol_class is not None

    async def app(scope: dict, receive: object, send: object) -> None:
        raise AssertionError("the app must not have run: the loop never turned")

    def feed(path: str, token: str) -> object:
        loop = asyncio.new_event_loop()
        try:
            config = uvicorn.Config(app, lifespan="off", log_level="critical")
            protocol = protocol_class(config, ServerState(), {}, _loop=loop)
            protocol.connection_made(_Transport())
            protocol.data_received(
                f"POST {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\n"
                "Content-Length: 0\r\n\r\n".encode()
            )
            sent = protocol.scope.get(SENT_KEY)
            tasks = list(protocol.tasks)
            for task in tasks:  # cancelled before their first step: the app never runs
                task.cancel()
            loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
            return sent
        finally:
            loop.close()

    good = issue_token(secret, 1, "thera", "therapist", 60)
    assert feed("/api/sessions", good) is None and not word.estop
    forged = issue_token("another key, not the server's, also 32+ bytes long", 1, "eve", "t", 60)
    assert feed("/api/estop", forged) is None and not word.estop
    sent = feed("/api/estop", good)
    assert isinstance(sent, SentPress) and sent.future is not None
    assert sent.future.result(5.0)["generations"] == {"6": word.generation}
    assert word.estop


@pytest.mark.parametrize("via", ["listener", "server"])
def test_a_device_press_sets_only_its_sessions_words_and_latches_nothing(
    service: EStopService, store: Database, audit: AuditWriter, tmp_path: Path, via: str
) -> None:
    if via == "listener":
        assert service.start_listener(tmp_path / "data")
    try:
        pressed_loop, other = SafetyBlock(), SafetyBlock()
        assert service.attach(1, pressed_loop) and service.attach(2, other)

        async def press() -> object:
            acting = asyncio.ensure_future(_loop_acting(pressed_loop, 55))
            pressed = await service.press_sessions(principal(store, "thera"), [1], "device exo-2")
            await acting
            return pressed

        pressed = asyncio.run(press())
        assert pressed.via == via  # type: ignore[attr-defined]
        assert pressed_loop.estop and not other.estop
        assert pressed.sessions == [1] and pressed.ticks == {"1": 55}  # type: ignore[attr-defined]
        assert not service.latched and not pressed.latch.latched  # type: ignore[attr-defined]
        assert service.attach(3, SafetyBlock()), "other devices may still start"
        assert audit_actions(store, audit) == [("thera", "estop", "device exo-2")]
        asyncio.run(service.reset(principal(store, "thera")))
        assert not pressed_loop.estop
    finally:
        service.close()
