"""Server settings: environment, defaults, and refusing to serve with the default secret."""

from __future__ import annotations

import subprocess

import pytest

from backend.settings import Settings
from controller.errors import ConfigError
from tests.backend.conftest import EXOTUTOR


def test_defaults_are_a_loopback_development_server(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("EXOTUTOR_HOST", "EXOTUTOR_PORT", "EXOTUTOR_PLANT", "EXOTUTOR_SECRET_KEY"):
        monkeypatch.delenv(name, raising=False)
    settings = Settings()
    assert (settings.host, settings.port, settings.plant) == ("127.0.0.1", 8000, "sim")
    assert settings.database_url is None  # SQLite in the data directory
    settings.check_deployable()


def test_environment_sets_every_field(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("EXOTUTOR_PLANT", "can")
    monkeypatch.setenv("EXOTUTOR_CAN_CHANNEL", "can1")
    monkeypatch.setenv("EXOTUTOR_CAN_NODE_IDS", '{"knee": 3}')
    monkeypatch.setenv("EXOTUTOR_VISER_PORT", "8090")
    s = Settings()
    assert s.plant == "can" and s.viser_port == 8090
    assert s.can_plant_options() == {
        "interface": "virtual",
        "channel": "can1",
        "bitrate": 500_000,
        "node_ids": {"knee": 3},
    }


def test_no_published_key_a_generated_one_and_none_for_real_drives(tmp_path) -> None:
    with pytest.raises(ConfigError, match="EXOTUTOR_SECRET_KEY"):
        Settings(plant="can").check_deployable()
    Settings(plant="can", secret_key="a" * 32).check_deployable()
    first = Settings(data_dir=tmp_path).signing_key()
    assert len(first) >= 32
    assert (tmp_path / "secret.key").stat().st_mode & 0o777 == 0o600
    assert Settings(data_dir=tmp_path).signing_key() == first  # generated once
    assert Settings(data_dir=tmp_path / "other").signing_key() != first  # random
    assert Settings(data_dir=tmp_path, secret_key="b" * 20).signing_key() == "b" * 20


def test_serve_refuses_to_start_and_says_why(tmp_path) -> None:
    env = {"EXOTUTOR_DATA_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"}
    done = subprocess.run(
        [EXOTUTOR, "serve", "--port", "8001"],
        env={**env, "EXOTUTOR_PLANT": "can"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "EXOTUTOR_SECRET_KEY" in done.stderr
    done = subprocess.run(
        [EXOTUTOR, "serve", "--port", "8001"],
        env={**env, "EXOTUTOR_PLANT": "bicycle"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and "EXOTUTOR_PLANT" in done.stderr


def test_demo_users_only_on_an_empty_store_and_only_on_a_laptop(tmp_path) -> None:
    from sqlalchemy import select

    from backend.commands import DEMO_PASSWORD, _add_demo_users
    from sessions.db import open_database
    from sessions.models import User
    from sessions.passwords import verify_password

    url = f"sqlite:///{tmp_path / 'store.sqlite'}"
    _add_demo_users(Settings(database_url=url))
    _add_demo_users(Settings(database_url=url))  # nothing added twice
    database = open_database(url)
    with database.session() as db:
        users = {u.username: u for u in db.scalars(select(User))}
    database.close()
    assert {n: u.role for n, u in users.items()} == {
        "therapist": "therapist",
        "researcher": "researcher",
        "admin": "admin",
    }
    assert verify_password(DEMO_PASSWORD, users["admin"].password_hash)
    with pytest.raises(ConfigError, match="--demo"):
        _add_demo_users(Settings(database_url=url, mode="production", secret_key="x" * 32))
