"""MCAP export (``exotutor export SESSION_ID --format mcap``): the file read back with the
``mcap`` reader, its channels and sample counts checked against the database."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from sqlalchemy import func, select

from controller.model.conventions import model_rad_to_clinical_deg
from controller.runtime.telemetry import PACKED_COLUMNS
from sessions.clinical_units import loop_period_ns, loop_time_ns
from sessions.db import DATABASE_URL_ENV, Database
from sessions.mcap_export import CLINICAL, GROUPS, SAFETY_TOPIC, STEP_METRICS_TOPIC, export_mcap
from sessions.models import StepMetric
from sessions.repository import add_safety_event
from sessions.telemetry import read_telemetry

from .conftest import record_run

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


def exotutor(url: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, DATABASE_URL_ENV: url}
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=120, env=env)


def test_the_command_writes_one_channel_per_signal_group_with_the_stored_samples(
    database: Database, db_url: str, sim_runs, tmp_path: Path
) -> None:
    sid = record_run(database, sim_runs[40.0], state="running")
    with database.transaction() as db:
        add_safety_event(
            db, sid, t_s=1.25, kind="rom_warning", joint="knee", value=71.0, limit=70.0
        )
    out = tmp_path / "s.mcap"
    proc = exotutor(db_url, "export", str(sid), "--format", "mcap", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    with database.session() as db:
        table = read_telemetry(db, sid)
        metric_rows = db.scalar(
            select(func.count()).select_from(StepMetric).where(StepMetric.session_id == sid)
        )
    frames = len(table)
    assert frames == sim_runs[40.0].q_rad.size // 3
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
        assert set(topics.values()) == {g.topic for g in (CLINICAL, *GROUPS)} | {
            STEP_METRICS_TOPIC,
            SAFETY_TOPIC,
        }
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["type"] == "object"
        assert {t: counts[t] for t in (g.topic for g in (CLINICAL, *GROUPS))} == {
            g.topic: frames for g in (CLINICAL, *GROUPS)
        }
        assert counts[STEP_METRICS_TOPIC] == metric_rows
        assert counts[SAFETY_TOPIC] == 1
        # the samples themselves: the knee angle and the loop clock, frame by frame
        knee, stamps = [], []
        safety = None
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic == "/exotutor/angles":
                body = json.loads(message.data)
                assert set(body) == {"t_s", "hip", "knee", "ankle"}
                knee.append(body["knee"]["q_rad"])
                stamps.append(message.log_time)
            elif channel.topic == SAFETY_TOPIC:
                safety = (json.loads(message.data), message.log_time)
    np.testing.assert_array_equal(np.float32(knee), table.column("q_rad[knee]"))
    t_s = table.column("t_s").astype(np.float64)
    stamps_ns = np.array(stamps, dtype=np.int64)  # the loop clock in integer ns: float32's
    np.testing.assert_allclose(stamps_ns, t_s * 1e9, atol=2e3)  # seconds to within 2 µs,
    within_swing = np.diff(stamps_ns)[np.diff(t_s) < 0.01]  # and exactly a tick apart
    assert set(within_swing.tolist()) == {5_000_000}
    assert safety is not None and safety[0]["kind"] == "rom_warning" and safety[1] == 1_250_000_000


def test_only_the_joints_the_exoskeleton_has_and_nan_as_null(
    database: Database, sim_runs, tmp_path: Path
) -> None:
    """A simulated session has no patient-torque estimate (NaN in the frames): null in JSON."""
    sid = record_run(database, sim_runs[10.0])
    with database.session() as db:
        summary = export_mcap(db, sid, tmp_path / "s.mcap")
    assert summary.frames == sim_runs[10.0].q_rad.size // 3
    with (tmp_path / "s.mcap").open("rb") as f:
        for _s, channel, message in make_reader(f).iter_messages(topics=["/exotutor/torques"]):
            body = json.loads(message.data)
            assert body["knee"]["tau_user_estimate_nm"] is None
            assert isinstance(body["knee"]["tau_robot_nm"], float)
            assert channel.topic == "/exotutor/torques"
            break


def test_a_missing_session_and_a_bad_format_exit_2_without_a_file(
    database: Database, db_url: str, tmp_path: Path
) -> None:
    out = tmp_path / "none.mcap"
    proc = exotutor(db_url, "export", "999", "--out", str(out))
    assert proc.returncode == 2 and "999" in proc.stderr and not out.exists()
    proc = exotutor(db_url, "export", "1", "--format", "bag", "--out", str(out))
    assert proc.returncode == 2 and "--format 'bag': allowed values are mcap" in proc.stderr


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_a_long_session_is_read_chunk_by_chunk(database: Database, tmp_path: Path) -> None:
    """The export's memory does not grow with the session (it streams stored chunks): 4x the
    frames, the same peak."""
    import tracemalloc

    from sessions.repository import create_patient, create_session
    from sessions.telemetry import append_rows

    peaks = {}
    for frames in (1500, 6000):
        with database.transaction() as db:
            patient = create_patient(db, f"P-LONG-{frames}")
            session = create_session(db, patient, controller_kind="fixed", controller_params={})
            rows = np.zeros((frames, len(PACKED_COLUMNS)), dtype=np.float32)
            rows[:, 0] = np.arange(frames) / 200.0
            append_rows(db, session.id, rows)
            sid = session.id
        tracemalloc.start()
        with database.session() as db:
            summary = export_mcap(db, sid, tmp_path / f"{frames}.mcap")
        peaks[frames] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert summary.frames == frames
    table_growth = (6000 - 1500) * len(PACKED_COLUMNS) * 4  # about 0.5 MB more telemetry
    assert peaks[6000] - peaks[1500] < 0.25 * table_growth, peaks


def test_the_clinical_channel_speaks_the_screens_units_and_every_field_has_one(
    database: Database, sim_runs, tmp_path: Path
) -> None:
    """Degrees and clinical signs, phase in %, counters as integers, the stamps those of the
    message; every field of every schema described with its unit."""
    sid = record_run(database, sim_runs[40.0])
    with database.session() as db:
        export_mcap(db, sid, tmp_path / "s.mcap")
        table = read_telemetry(db, sid)
    knee, phase, steps = [], [], []
    with (tmp_path / "s.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None

        def described(title: str, props: dict) -> None:
            for name, prop in props.items():
                assert prop.get("description"), f"{title}.{name} has no description"
                described(f"{title}.{name}", prop.get("properties", {}))

        for schema in summary.schemas.values():
            described(schema.name, json.loads(schema.data)["properties"])
        meta = next(iter(reader.iter_metadata()))
        assert meta.metadata["schema_version"] == "2"
        for _s, _c, message in reader.iter_messages(topics=[CLINICAL.topic]):
            body = json.loads(message.data)
            assert body["t_ns"] == message.log_time
            knee.append(body["knee"]["deg"])
            phase.append(body["phase_pct"])
            steps.append(body["step"])
    assert all(type(s) is int for s in steps)
    q = model_rad_to_clinical_deg(table.joint("q_rad").astype(np.float64))
    np.testing.assert_allclose(knee, q[:, 1], rtol=1e-12)
    assert 20.0 < max(knee) < 80.0  # knee flexion in swing, degrees (model: negative rad)
    np.testing.assert_allclose(phase, 100.0 * table.column("phase").astype(np.float64))


def test_float32_seconds_become_the_loops_ticks_in_integer_ns() -> None:
    """Half an hour at 200 Hz stored as float32 seconds (±60 µs off by then): back on the tick
    grid exactly; a run that starts off the grid (a swing after a stance) keeps its start."""
    ticks = np.arange(200 * 1800)
    t32 = (ticks * 0.005).astype(np.float32)
    assert np.abs(t32.astype(np.float64) - ticks * 0.005).max() > 1e-5  # float32 is off
    period = loop_period_ns(t32)
    assert period == 5_000_000
    np.testing.assert_array_equal(loop_time_ns(t32, period), ticks.astype(np.int64) * period)
    swing = (1.0943 + np.arange(50) * 0.005).astype(np.float32)
    ns = loop_time_ns(swing, period)
    assert ns[0] == 1_094_300_000 and set(np.diff(ns).tolist()) == {period}
