"""The dashboard with two sites: a member of both picks the new patient's site, and a site's
admin gets the admin screen with her site's users and sites only. A server of its own (a
second site would make the shared server's ``users add`` need ``--site``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from backend.devserver import PASSWORD, LiveServer
from tests.backend.conftest import add_member, run_cli, start_server, stop_server
from tests.frontend.pages import api_get, expect, log_in, tid


@pytest.fixture(scope="module")
def two_sites(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    server = start_server(tmp_path_factory.mktemp("sites-browser"))
    try:
        run_cli(server, "sites", "add", "ward-b")
        add_member(server, "mira", "therapist", "default", "ward-b")
        add_member(server, "anna", "therapist", "default")
        add_member(server, "bob", "therapist", "ward-b")
        add_member(server, "sue", "therapist", "ward-b:admin")
        yield server
    finally:
        stop_server(server)


@pytest.fixture
def fresh_page(browser: Any, two_sites: LiveServer) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    try:
        yield page
    finally:
        context.close()
    assert errors == []


def test_a_member_of_two_sites_picks_the_patients_site(
    fresh_page: Any, two_sites: LiveServer
) -> None:
    page = fresh_page
    log_in(page, two_sites.base_url, "mira", PASSWORD)
    page.click(tid("patient-new"))
    expect(page.locator(tid("patient-site-label"))).to_be_visible()
    page.select_option(tid("patient-site"), "ward-b")
    page.fill(tid("patient-code"), "PW-1")
    page.click(tid("patient-submit"))
    expect(page.locator(tid("patient-form"))).to_be_hidden()
    patients = {p["code"]: p["site"] for p in api_get(page, "/patients")["body"]}
    assert patients == {"PW-1": "ward-b"}


def test_a_site_admin_sees_her_sites_users_only(fresh_page: Any, two_sites: LiveServer) -> None:
    page = fresh_page
    log_in(page, two_sites.base_url, "sue", PASSWORD)
    page.click(tid("nav-admin"))
    expect(page.locator(tid("admin-site-ward-b"))).to_be_visible()
    expect(page.locator(tid("admin-site-default"))).to_have_count(0)
    expect(page.locator(tid("admin-site-form"))).to_be_hidden()
    expect(page.locator(tid("admin-user-bob"))).to_be_visible()
    expect(page.locator(tid("admin-user-anna"))).to_have_count(0)
    expect(page.locator(tid("admin-error"))).to_be_hidden()
