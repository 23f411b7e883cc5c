"""The dashboard's pages as the browser tests drive them: Chromium, the selectors
(``data-testid``), and the steps every test repeats (log in, a patient, a session).

Playwright drives Debian's ``/usr/bin/chromium`` (its own browser download does not work
on these machines); without either, a test module importing this is skipped and says why.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
]
TIMEOUT_MS = 20_000
"""Longest wait for one thing to show (a loop starting, a stream arriving), ms."""

try:
    from playwright import sync_api
except ImportError:  # the browser tests skip (tests/frontend/conftest.py)
    sync_api = None  # type: ignore[assignment]

MISSING = (
    "playwright is not installed (pip install playwright)"
    if sync_api is None
    else None
    if CHROMIUM.exists()
    else f"{CHROMIUM} not found: install Debian's chromium (apt-get install chromium)"
)
"""Why the browser tests cannot run here, or None."""

expect: Any = sync_api.expect if sync_api is not None else None
if expect is not None:
    expect.set_options(timeout=TIMEOUT_MS)


def tid(name: str) -> str:
    return f'[data-testid="{name}"]'


def origin(url: str) -> str:
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}"


def log_in(page: Any, base_url: str, username: str, password: str) -> None:
    """Log in through the form; the workspace shows and names the user."""
    page.goto(base_url + "/")
    expect(page.locator(tid("estop"))).to_be_visible()  # on the login form too
    page.fill(tid("login-username"), username)
    page.fill(tid("login-password"), password)
    page.click(tid("login-submit"))
    expect(page.locator(tid("workspace"))).to_be_visible()
    expect(page.locator(tid("current-user"))).to_contain_text(username)


def create_patient(page: Any, code: str) -> None:
    page.click(tid("patient-new"))
    page.fill(tid("patient-code"), code)
    page.fill(tid("patient-birth-year"), "1961")
    page.fill(tid("patient-height"), "1.74")
    page.fill(tid("patient-mass"), "78")
    page.select_option(tid("patient-affected-side"), "left")
    page.click(tid("patient-submit"))
    expect(page.locator(tid("patient-form"))).to_be_hidden()
    selected = page.locator(f"{tid('patient-select')} option:checked")
    expect(selected).to_contain_text(code)


def create_session(page: Any, controller: str, duration_s: float = 120.0) -> int:
    page.select_option(tid("session-controller"), controller)
    page.fill(tid("session-duration"), str(duration_s))
    page.click(tid("session-create"))
    expect(page.locator(tid("session-state"))).to_have_text("created")
    return int(page.locator(tid("session-id")).inner_text())


def api_get(page: Any, path: str) -> Any:
    """GET through the page's own token: what the server holds, not what the page shows."""
    return page.evaluate(
        """async (path) => {
            const token = sessionStorage.getItem("exotutor.token");
            const r = await fetch("/api" + path, {headers: {Authorization: `Bearer ${token}`}});
            return {status: r.status, body: await r.json()};
        }""",
        path,
    )


def number_in(page: Any, name: str) -> float:
    text = page.locator(tid(name)).inner_text()
    return float(text.replace("–", "nan"))
