"""Fixtures of the tests that drive the hardware path and the loop: leak checks, a fresh virtual channel, fast settings.

After every test (as python-can's own ``test/conftest.py`` does for virtual channels) the
autouse fixture fails the test if it left a virtual CAN channel open (a bus not shut down),
a thread it started still running (a notifier, a cyclic task, the emulator's service
thread), a child process alive, or an exception raised in any thread that the test did not
declare with the ``thread_errors`` fixture.
"""

from __future__ import annotations

import multiprocessing
import threading
import time
import uuid
from collections.abc import Iterator

import pytest
from can.interfaces import virtual

from controller.hardware.settings import CanSettings
from controller.system.setup import SimulationSetup


class ExpectedThreadErrors:
    """Thread exceptions a test causes on purpose (e.g. a bus shut down under its reader)."""

    def __init__(self) -> None:
        self.allowed: list[tuple[type[BaseException], str]] = []

    def allow(self, exc_type: type[BaseException], thread_name_part: str) -> None:
        self.allowed.append((exc_type, thread_name_part))

    def unexpected(self, errors: list) -> list:
        return [
            e
            for e in errors
            if not any(
                isinstance(e.exc_value, t) and e.thread is not None and part in e.thread.name
                for t, part in self.allowed
            )
        ]


@pytest.fixture
def thread_errors(no_leaks: ExpectedThreadErrors) -> ExpectedThreadErrors:
    """Declare the thread exceptions this test expects."""
    return no_leaks


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[ExpectedThreadErrors]:
    before = set(threading.enumerate())
    expected = ExpectedThreadErrors()
    errors: list[threading.ExceptHookArgs] = []
    previous_hook = threading.excepthook
    threading.excepthook = errors.append
    try:
        yield expected
    finally:
        threading.excepthook = previous_hook
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra and not multiprocessing.active_children():
            break
        time.sleep(0.02)
    with virtual.channels_lock:
        open_channels = list(virtual.channels)
    assert not open_channels, f"virtual CAN channels left open: {open_channels}"
    assert not extra, f"threads left running: {[t.name for t in extra]}"
    assert not multiprocessing.active_children(), "a child process was left running"
    unexpected = expected.unexpected(errors)
    assert not unexpected, f"exceptions in threads: {[(e.thread, e.exc_value) for e in unexpected]}"


@pytest.fixture
def channel() -> str:
    """A virtual CAN channel name no other test uses."""
    return f"test-{uuid.uuid4().hex[:10]}"


@pytest.fixture
def settings(channel: str) -> CanSettings:
    """Virtual bus settings with short timeouts (the emulator answers in about 1 ms).

    The TxPDO timeout is generous: the tests run beside others on two shared cores, and a
    late TxPDO there would be a test artefact, not the fault under test.
    """
    return CanSettings(
        interface="virtual",
        channel=channel,
        sdo_timeout_s=0.2,
        boot_timeout_s=1.0,
        tpdo_timeout_s=0.3,
        host_heartbeat_ms=20,
        host_heartbeat_timeout_ms=400,
        drive_heartbeat_ms=20,
        drive_heartbeat_timeout_ms=400,
    )


@pytest.fixture
def setup() -> SimulationSetup:
    """The seed's set-up: knee active (one drive), hip and ankle passive (two encoders)."""
    return SimulationSetup(seed=11)
