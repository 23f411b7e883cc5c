"""FHIR export: a real (simulated, recorded) session's bundle is valid FHIR, pseudonymous,
and carries every figure with its UCUM unit and, where LOINC has one, its LOINC code."""

from __future__ import annotations

import copy
import json

import pytest
from pydantic import ValidationError

from sessions import fhir
from sessions.db import Database
from sessions.outcomes import session_outcome
from sessions.repository import get_session

from .conftest import record_run


def test_a_recorded_session_is_a_valid_pseudonymous_bundle(database: Database, sim_runs) -> None:
    sid = record_run(database, sim_runs[40.0])
    with database.transaction() as db:
        session = get_session(db, sid)
        session.notes = "tolerated well"
        session.scenario = {"speed_kmh": 1.9}
    with database.session() as db:
        document = fhir.bundle(db, sid)
        outcome = session_outcome(db, get_session(db, sid))
    parsed = fhir.validate(json.loads(json.dumps(document)))  # what a client would receive
    assert parsed.type == "collection"
    resources = [e["resource"] for e in document["entry"]]
    kinds = [r["resourceType"] for r in resources]
    assert kinds[:2] == ["Patient", "Procedure"] and set(kinds[2:]) == {"Observation"}
    patient, procedure = resources[0], resources[1]
    assert patient["identifier"][0]["value"] == "P-001"
    assert "name" not in patient and "birthDate" not in patient  # pseudonymous
    assert "1961" not in json.dumps(document) and "MCA" not in json.dumps(document)
    assert procedure["status"] == "completed" and procedure["note"][0]["text"] == "tolerated well"
    urls = {e["fullUrl"] for e in document["entry"]}
    for obs in resources[2:]:
        assert obs["subject"]["reference"] == document["entry"][0]["fullUrl"]
        assert obs["partOf"][0]["reference"] == document["entry"][1]["fullUrl"] in urls
        assert obs["valueQuantity"]["system"] == "http://unitsofmeasure.org"
    by_code = {o["code"]["coding"][0]["code"]: o for o in resources[2:]}
    steps = by_code["55423-8"]
    assert steps["code"]["coding"][0]["system"] == "http://loinc.org"
    assert steps["valueQuantity"]["value"] == outcome.steps == 2 * sim_runs[40.0].steps
    assert by_code["55411-3"]["valueQuantity"]["code"] == "min"
    assert by_code["distance"]["valueQuantity"]["code"] == "m"
    knee = [o for o in resources[2:] if o.get("bodySite", {}).get("text") == "knee joint"]
    assert {o["valueQuantity"]["code"] for o in knee} == {"deg", "%"}


def test_an_invalid_bundle_is_refused(database: Database, sim_runs) -> None:
    sid = record_run(database, sim_runs[10.0])
    with database.session() as db:
        document = fhir.bundle(db, sid)
    broken = copy.deepcopy(document)
    del broken["entry"][2]["resource"]["status"]  # required by FHIR
    with pytest.raises(ValidationError, match="status"):
        fhir.validate(broken)
