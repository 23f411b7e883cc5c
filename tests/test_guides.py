"""The guides in docs/ say what the code does: every controller parameter, grid key, safety
event, screen label and seed number they must describe is found in them (a renamed label or a
new parameter fails here until the guide says it)."""

from __future__ import annotations

import re

import pytest

from controller.control.base import CONTROLLER_KINDS
from controller.runtime.alarms import EVENT_WORDS, SAFETY_STATES
from controller.sim.cohort import AXES
from controller.sim.studies import SEED_TABLE_9, SEED_TABLE_10
from tests.paths import REPO

DOCS = REPO / "docs"
PAGES = sorted(p.name for p in DOCS.glob("*.md"))
README_MAX_LINES = 200
"""The README is read in five minutes; the reference lives in docs/."""
ISSUE_NUMBER = re.compile(r"\bissues? \d+", re.IGNORECASE)


def read(name: str) -> str:
    return (DOCS / name).read_text(encoding="utf-8")


def readme() -> str:
    return (REPO / "README.md").read_text(encoding="utf-8")


@pytest.mark.parametrize("name", PAGES)
def test_each_page_has_content_and_the_readme_links_it(name: str) -> None:
    assert len(read(name)) > 500
    assert f"(docs/{name})" in readme()


def test_the_readme_is_short_and_links_the_reference() -> None:
    assert len(readme().splitlines()) <= README_MAX_LINES
    for page in ("cli.md", "performance.md", "reproducing-the-seed.md", "architecture.md"):
        assert f"(docs/{page})" in readme()


@pytest.mark.parametrize("name", ["README.md", *(f"docs/{p}" for p in PAGES)])
def test_the_docs_describe_the_code_not_its_history(name: str) -> None:
    text = (REPO / name).read_text(encoding="utf-8")
    assert not ISSUE_NUMBER.findall(text), f"{name} names an issue: {ISSUE_NUMBER.findall(text)}"


@pytest.mark.parametrize("kind", list(CONTROLLER_KINDS))
def test_the_researcher_guide_lists_every_parameter_of_every_controller(kind: str) -> None:
    text = read("researcher-guide.md")
    assert f"**`{kind}`**" in text
    accepted = CONTROLLER_KINDS.accepted(CONTROLLER_KINDS.resolve(kind)) or []
    for name in accepted:
        assert f"| `{name}` |" in text, f"{kind}.{name} is not in the researcher guide"


def test_the_researcher_guide_lists_every_grid_key() -> None:
    text = read("researcher-guide.md")
    for axis in AXES:
        assert f"`{axis.key}`" in text, axis.key


def test_the_therapist_guide_names_every_safety_event_and_badge_as_the_screen_shows_them() -> None:
    text = read("therapist-guide.md")
    for kind, words in EVENT_WORDS.items():
        assert words in text, f"{kind}: {words!r}"
    for state in SAFETY_STATES:
        assert f"`{state}`" in text, state


def test_the_therapist_guide_explains_every_readout_and_control_of_the_screen() -> None:
    text = read("therapist-guide.md")
    html = (REPO / "frontend" / "index.html").read_text()
    labels = set(re.findall(r'class="label">([^<]+)<', html))
    assert len(labels) >= 8
    for words in (
        *labels,
        "Guidance α",
        "Effort β",
        "Impairment preset",
        "E-STOP LATCHED",
        "Reset e-stop",
        "Repeat last session's settings",
    ):
        assert words in html, f"{words!r} is no longer on the screen"
        assert words in text, f"{words!r} is not explained in the therapist guide"


def test_the_seed_page_gives_the_commands_and_the_seeds_numbers_as_the_code_has_them() -> None:
    text = read("reproducing-the-seed.md")
    for command in (
        "exotutor study seed-table-10",
        "exotutor study seed-5-2",
        "exotutor estimate scenarios/seed-table-2.toml",
    ):
        assert command in text
    for trial in SEED_TABLE_10.values():
        for numbers in trial.values():
            for value in numbers.values():
                assert f"{value:.2f}" in text
    for case, numbers in SEED_TABLE_9.items():
        assert f"| {case} | " in text
        assert f"{numbers['e_rms_deg']:.4f}" in text
