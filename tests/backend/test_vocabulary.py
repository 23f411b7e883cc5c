"""One vocabulary: the report, the 3D view, the API and the browser say each safety event and
each state in the words of :mod:`controller.runtime.alarms` (and :mod:`sessions.state`), and the
browser's code keeps no copy of them."""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import pytest

from backend import viewer
from backend.routes.sessions import presets
from backend.vocabulary import browser_limits, browser_vocabulary
from controller.runtime import alarms
from controller.runtime.loop import REARM_RAMP_S
from sessions.formatting import MISSING, format_number
from sessions.outcomes import EventGroup, UnassistedSpan, default_stiffness_ceiling
from sessions.state import ACTIVE_STATES, TERMINAL_STATES, SessionState
from tests.paths import REPO

KINDS = (*alarms.EVENT_KINDS, *alarms.SESSION_EVENT_KINDS)
FRONTEND = REPO / "frontend"


def _group(kind: str) -> EventGroup:
    return EventGroup(kind, "knee", 2, 1.0, 3.0, 10.5, 10.0, "knee at 10.50 rad/s (limit 10.0)")


@pytest.mark.parametrize("kind", KINDS)
def test_the_report_the_api_and_the_module_give_each_kind_the_same_words(kind: str) -> None:
    words = alarms.EVENT_WORDS[kind]
    sentence = alarms.event_sentence(
        kind, "knee", 10.5, 10.0, "knee at 10.50 rad/s (limit 10.0)", format_number
    )
    group = _group(kind)
    assert group.words == words and group.as_dict()["words"] == words
    assert group.as_dict()["sentence"] == sentence
    span = UnassistedSpan(1.0, 3.0, kind, "knee", group.message, 10.5, 10.0).as_dict()
    assert (span["words"], span["sentence"]) == (words, sentence)
    entry = browser_vocabulary()["events"][kind]
    assert entry["words"] == words
    assert entry["sentence"] == alarms.EVENT_SENTENCES[kind]
    assert entry["priority"] == alarms.EVENT_PRIORITY.get(kind)


def test_a_stop_reads_in_clinical_units_and_a_missing_number_as_everywhere_else() -> None:
    velocity = _group("velocity_limit").sentence
    assert velocity == "joint speed at the knee: 602°/s (limit 573°/s)"
    late = alarms.event_sentence("stale_measurement", "", None, 50.0, "", format_number)
    assert late == f"no sensor reading for {MISSING} ms (limit 50 ms)"
    assert format_number(math.nan) == format_number(None) == MISSING
    assert alarms.event_sentence("new_kind", None, None, None, "", format_number) == "new_kind"


def test_the_3d_view_labels_each_safety_state_from_the_module() -> None:
    assert viewer.SAFETY_STATES is alarms.SAFETY_STATES
    assert set(alarms.SAFETY_STATE_LABELS) == set(alarms.SAFETY_STATES)
    snapshot = viewer.ViewSnapshot(
        t_s=1.0,
        phase=0.5,
        q_rad=viewer.STANDING_MODEL_RAD,
        q_ref_rad=viewer.STANDING_MODEL_RAD,
        q_other_rad=viewer.STANDING_MODEL_RAD,
        tau_robot_nm=[0.0, 0.0, 0.0],
        active=(False, True, False),
        torque_limit_nm=50.0,
        safety_state="estop",
    )
    assert snapshot.safety_state in alarms.SAFETY_STATE_LABELS


def test_presets_give_the_browser_the_vocabulary_the_session_states_and_the_limits() -> None:
    body = presets(SimpleNamespace(username="t", role="therapist"))  # type: ignore[arg-type]
    words = body["vocabulary"]
    assert words == browser_vocabulary()
    assert words["safety_states"] == list(alarms.SAFETY_STATES)
    assert words["safety_state_labels"] == alarms.SAFETY_STATE_LABELS
    assert set(words["events"]) == set(KINDS)
    assert words["session_states"] == [s.value for s in SessionState]
    assert set(words["live_states"]) == {s.value for s in ACTIVE_STATES}
    assert set(words["terminal_states"]) == {s.value for s in TERMINAL_STATES}
    assert body["limits"] == browser_limits()
    assert body["limits"]["rearm_ramp_s"] == REARM_RAMP_S
    assert body["limits"]["stiffness_ceiling_nm_per_rad"] == default_stiffness_ceiling()
    assert (
        default_stiffness_ceiling()
        == body["controller_defaults"]["optimal"]["stiffness_max_nm_per_rad"]
    )


STATE_NAMES = {*alarms.SAFETY_STATES, *(s.value for s in SessionState)}
_LIST = re.compile(r"""[\[({]\s*(["'])(\w+)\1\s*,\s*(["'])(\w+)\3""")


@pytest.mark.parametrize(
    "path", sorted([FRONTEND / "app.js", *(FRONTEND / "js").glob("*.js")], key=str)
)
def test_the_browser_code_keeps_no_list_of_states_and_no_copy_of_the_limits(path: object) -> None:
    text = path.read_text(encoding="utf-8")  # type: ignore[attr-defined]
    for match in _LIST.finditer(text):
        pair = {match.group(2), match.group(4)}
        assert not pair <= STATE_NAMES, f"{path}: a list of states {match.group(0)!r}"
    assert "over 2 s" not in text, path
    assert not re.search(r"\b150\b", text), path
    for words in ('"E-STOP pressed"', "`joint speed${", '"connection to the drive lost"'):
        assert words not in text, f"{path}: {words!r} belongs to the vocabulary"
