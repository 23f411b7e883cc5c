"""``exotutor doctor`` on a good and on a broken installation, both made in temporary
directories and checked with the real command (its lines, its JSON, its exit code)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

from backend.devserver import EXOTUTOR, free_port
from sessions.db import open_database

NAMES = (
    "settings",
    "key",
    "trusted hosts",
    "TLS",
    "database",
    "latch file",
    "CAN",
    "real-time",
    "numba cache",
)


def doctor(*args: str, **env: str) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("EXOTUTOR_", "NUMBA_"))}
    return subprocess.run(
        [EXOTUTOR, "doctor", *args],
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_a_good_installation_is_all_ok(tmp_path: Path) -> None:
    data = tmp_path / "data"
    url = f"sqlite:///{tmp_path / 'store.sqlite'}"
    open_database(url).close()  # created and migrated, as the server's first start does
    env = {
        "EXOTUTOR_DATA_DIR": str(data),
        "EXOTUTOR_DATABASE_URL": url,
        "EXOTUTOR_LOOP_REALTIME_PRIORITY": "0",  # this machine's rights are not the test
        "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
    }
    done = doctor("--json", **env)
    assert done.returncode == 0, done.stdout + done.stderr
    checks = {c["name"]: c for c in json.loads(done.stdout)}
    assert tuple(checks) == NAMES
    assert {c["status"] for c in checks.values()} == {"OK"}, checks
    assert "reachable, migrated" in checks["database"]["message"]
    assert "writable" in checks["latch file"]["message"]
    assert not list(data.glob("*")) if data.exists() else True  # it wrote nothing there
    lines = doctor(**env).stdout.splitlines()
    assert len(lines) == len(NAMES) and all(line.startswith("OK ") for line in lines)


def test_a_broken_installation_says_what_is_wrong_and_fails(tmp_path: Path) -> None:
    not_a_dir = tmp_path / "a-file"
    not_a_dir.write_text("")
    bad_cert = tmp_path / "server.crt"
    bad_cert.write_text("not a certificate")
    env = {
        "EXOTUTOR_HOST": "0.0.0.0",
        "EXOTUTOR_DATA_DIR": str(not_a_dir / "data"),
        "EXOTUTOR_DATABASE_URL": f"postgresql+psycopg://exotutor@127.0.0.1:{free_port()}/x",
        "EXOTUTOR_TLS_CERT": str(bad_cert),
        "EXOTUTOR_TLS_KEY": str(bad_cert),
        "EXOTUTOR_PLANT": "can",
        "EXOTUTOR_CAN_INTERFACE": "socketcan",
        "EXOTUTOR_CAN_CHANNEL": "nosuchcan7",
        "NUMBA_CACHE_DIR": str(not_a_dir / "numba"),
    }
    done = doctor("--json", **env)
    assert done.returncode == 1, done.stdout + done.stderr
    checks = {c["name"]: c for c in json.loads(done.stdout)}
    assert tuple(checks) == NAMES
    status = {name: c["status"] for name, c in checks.items()}
    for failing in ("key", "trusted hosts", "TLS", "database", "latch file", "CAN"):
        assert status[failing] == "FAIL", checks[failing]
    assert status["numba cache"] == "WARN"
    said = {name: c["message"] for name, c in checks.items()}
    assert "EXOTUTOR_SECRET_KEY" in said["key"] and "openssl rand" in said["key"]
    assert "EXOTUTOR_TRUSTED_HOSTS" in said["trusted hosts"]
    assert "cannot be loaded" in said["TLS"] and "private key" in said["TLS"]
    assert "not reachable" in said["database"] and "firewall" in said["database"]
    assert "not a directory" in said["latch file"] and "EXOTUTOR_DATA_DIR" in said["latch file"]
    assert "nosuchcan7" in said["CAN"] and "no such network interface" in said["CAN"]
    # the text form: one line per check, the status first
    lines = doctor(**env).stdout.splitlines()
    assert [line.split()[0] for line in lines].count("FAIL") == 6


def test_settings_that_do_not_parse_are_one_failure(tmp_path: Path) -> None:
    done = doctor(EXOTUTOR_VISER_HOST="0.0.0.0", EXOTUTOR_DATA_DIR=str(tmp_path))
    assert done.returncode == 1
    assert done.stdout.startswith("FAIL") and "EXOTUTOR_VISER_HOST = 0.0.0.0" in done.stdout


def test_each_device_with_drives_has_its_can_checked(tmp_path: Path) -> None:
    """One line per device with drives (real or emulated), after the installation's CAN: its
    interface opened with python-can, in words an IT department acts on; a simulated device
    has none, a device wired to another server is checked there."""
    url = f"sqlite:///{tmp_path / 'store.sqlite'}"
    open_database(url).close()
    env = {
        "EXOTUTOR_DATA_DIR": str(tmp_path / "data"),
        "EXOTUTOR_DATABASE_URL": url,
        "EXOTUTOR_LOOP_REALTIME_PRIORITY": "0",
        "EXOTUTOR_SERVER_NAME": "ward-1",
        "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
    }
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("EXOTUTOR_", "NUMBA_"))}
    for device in (
        ("exo-emulated", "--plant", "can-emulator", "--interface", "virtual", "--channel", "d1"),
        ("exo-unplugged", "--plant", "can", "--interface", "socketcan", "--channel", "nocan8"),
        ("exo-nodriver", "--plant", "can", "--interface", "nosuchdriver", "--channel", "x"),
        ("exo-ward2", "--plant", "can", "--interface", "socketcan", "--channel", "can0",
         "--owner-host", "ward-2"),
        ("sim-1", "--plant", "sim"),
    ):  # fmt: skip
        added = subprocess.run(
            [EXOTUTOR, "devices", "add", device[0], "--site", "default", *device[1:]],
            env={**clean, **env},
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert added.returncode == 0, added.stderr
    done = doctor("--json", **env)
    assert done.returncode == 1, done.stdout + done.stderr
    checks = {c["name"]: c for c in json.loads(done.stdout)}
    names = list(checks)
    assert names[names.index("CAN") + 1 : names.index("real-time")] == [
        "CAN exo-emulated",
        "CAN exo-nodriver",
        "CAN exo-unplugged",
        "CAN exo-ward2",
    ]
    said = {name: (c["status"], c["message"]) for name, c in checks.items()}
    assert said["CAN exo-emulated"][0] == "OK" and "opens" in said["CAN exo-emulated"][1]
    assert said["CAN exo-unplugged"][0] == "FAIL"
    assert "no such network interface" in said["CAN exo-unplugged"][1]
    assert "nocan8" in said["CAN exo-unplugged"][1]
    assert said["CAN exo-nodriver"][0] == "FAIL"
    assert "cannot be opened" in said["CAN exo-nodriver"][1]
    assert "driver is installed" in said["CAN exo-nodriver"][1]
    assert said["CAN exo-ward2"][0] == "OK" and "checked there" in said["CAN exo-ward2"][1]
    assert {s for n, (s, _m) in said.items() if not n.startswith("CAN ")} == {"OK"}
