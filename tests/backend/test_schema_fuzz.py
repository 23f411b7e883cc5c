"""The API fuzzed from its own OpenAPI schema (schemathesis): never a server error.

It runs against a server of its own: fuzzing presses the e-stop and creates sessions, which
must not leak into the other tests' server.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from tests.backend.conftest import LiveServer, start_server, stop_server

EXAMPLES_PER_OPERATION = 12


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    server = start_server(
        Path(tmp_path_factory.mktemp("fuzz")), {"EXOTUTOR_VISER_ENABLED": "false"}
    )
    server.add_user("fuzz-admin", "admin")
    try:
        yield server
    finally:
        stop_server(server)


@pytest.fixture(scope="module")
def api_schema(fuzz_server: LiveServer) -> schemathesis.BaseSchema:
    return schemathesis.openapi.from_url(f"{fuzz_server.base_url}/openapi.json")


def test_no_server_errors(api_schema: schemathesis.BaseSchema, fuzz_server: LiveServer) -> None:
    token = fuzz_server.token("fuzz-admin")
    headers = {"Authorization": f"Bearer {token}"}
    failures: list[str] = []
    operations = 0
    for result in api_schema.get_all_operations():
        operation = result.ok()
        operations += 1

        @given(case=operation.as_strategy())
        @settings(
            max_examples=EXAMPLES_PER_OPERATION,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def call(case: schemathesis.Case) -> None:
            response = case.call(headers=headers, timeout=60)
            if response.status_code >= 500:
                failures.append(
                    f"{case.method} {case.formatted_path} -> {response.status_code}: "
                    f"{response.text[:300]} (body {case.body!r}, query {case.query!r})"
                )

        call()
    assert operations >= 20, f"only {operations} operations in the schema"
    assert not failures, "\n".join(failures[:20])
