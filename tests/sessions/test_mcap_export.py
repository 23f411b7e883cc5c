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

from controller.runtime.telemetry import PACKED_COLUMNS
from sessions.db import DATABASE_URL_ENV, Database
from sessions.mcap_export import GROUPS, SAFETY_TOPIC, STEP_METRICS_TOPIC, export_mcap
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
        assert set(topics.values()) == {g.topic for g in GROUPS} | {
            STEP_METRICS_TOPIC,
            SAFETY_TOPIC,
        }
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["type"] == "object"
        assert {t: counts[t] for t in (g.topic for g in GROUPS)} == {
            g.topic: frames for g in GROUPS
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
    np.testing.assert_array_equal(
        np.array(stamps), np.round(table.column("t_s").astype(np.float64) * 1e9).astype(np.int64)
    )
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
