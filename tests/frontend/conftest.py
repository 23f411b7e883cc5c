"""Browser fixtures: one Chromium per module, a fresh page per test that records every
script error and refuses every request but our server's (the clinic reaches no CDN)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import pytest

from tests.frontend.pages import CHROMIUM, CHROMIUM_ARGS, MISSING, TIMEOUT_MS, origin, sync_api


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Without Chromium or Playwright every browser test is skipped, saying why."""
    if MISSING is None:
        return
    here = str(__file__).rsplit("/", 1)[0]
    for item in items:
        if str(item.fspath).startswith(here):
            item.add_marker(pytest.mark.skip(reason=MISSING))


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """One Chromium for the module (a launch takes seconds of the two cores)."""
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture
def foreign_requests() -> list[str]:
    """URLs the page asked for outside our server (blocked: the clinic reaches no CDN), and
    the 3D view's page (blocked too, see ``page``)."""
    return []


@pytest.fixture
def page(browser: Any, live_server: Any, foreign_requests: list[str]) -> Iterator[Any]:
    """A fresh page that records every script error; a test fails if the page had any.

    Requests to anything but the server (and its e-stop listener's door, on the server's host)
    are recorded and refused, and so is the 3D view's
    page (``/viewer/``, relayed by the server): its WebGL scene, drawn in software here, would
    cost seconds of the two CPUs; that the page embeds it is checked on the iframe's address.
    """
    context = browser.new_context(accept_downloads=True, viewport={"width": 1400, "height": 1000})
    server = origin(live_server.base_url)

    host = urlsplit(live_server.base_url).hostname

    def only_our_server(route: Any) -> None:
        url = route.request.url
        parts = urlsplit(url)
        ours = origin(url) == server and not parts.path.startswith("/viewer/")
        door = parts.hostname == host and parts.path == "/api/estop/direct"  # the e-stop's own
        if ours or door:
            route.continue_()
        else:
            foreign_requests.append(url)
            route.abort()

    context.route("**/*", only_our_server)
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(f"page error: {exc}"))
    page.on(
        "console",
        lambda msg: (
            errors.append(f"console {msg.type}: {msg.text}") if msg.type == "error" else None
        ),
    )
    try:
        yield page
    finally:
        context.close()
    # A 4xx the page asked for and showed (a refused α) is logged by Chromium as a failed
    # resource; only script errors count.
    script_errors = [e for e in errors if "Failed to load resource" not in e]
    assert not script_errors, script_errors


@pytest.fixture(scope="session")
def therapist(live_server: Any) -> tuple[str, str]:
    """A therapist's name and password (added once: the CLI takes seconds)."""
    live_server.add_user("tess", "therapist", "tess-password-1")
    return "tess", "tess-password-1"
