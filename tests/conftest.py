"""Shared fixtures: a subject, its leg model, seeded random states, and a live server.

``live_server`` is a real exotutor server (``exotutor serve`` under uvicorn on loopback, a
free port, its own SQLite database and 3D view port, users added with the real CLI). It is
session-scoped and started only when a test asks for it: the backend and the browser tests
share one.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from backend.devserver import LiveServer, start_server, stop_server
from controller.model.anthropometry import ExoskeletonLinks, Subject, leg_parameters
from controller.model.dynamics import LegModel
from tests.postgres import postgres_server  # noqa: F401  (the fixture, for every test dir)


@pytest.fixture
def subject() -> Subject:
    return Subject(mass_kg=85.0, height_m=1.77)


@pytest.fixture
def leg(subject: Subject) -> LegModel:
    return LegModel(leg_parameters(subject, ExoskeletonLinks()))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    tmp = tmp_path_factory.mktemp("server")
    server = start_server(tmp)
    for name, role in (("thera", "therapist"), ("resa", "researcher"), ("admin", "admin")):
        server.add_user(name, role)
    try:
        yield server
    finally:
        stop_server(server)  # its log stays in pytest's temporary directory
