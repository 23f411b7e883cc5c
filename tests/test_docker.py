"""The container files (docker/): what can be checked without Docker, which does not run here.

The image's command is the README's ``exotutor serve``; every EXOTUTOR_* variable the
Dockerfile and the compose file set is a setting the server reads, and together they make a
server that starts (TLS at the proxy, trusted hosts, a key); the compose file parses and
wires PostgreSQL, its volume and the secrets, and a TLS proxy that is the only service with
published ports (no 3D view port); the entrypoint turns secret files into the variables; the
build step that compiles the numba kernels really fills the cache dir.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from backend.settings import Settings
from sessions.db import DATA_DIR_ENV
from tests.paths import REPO

DOCKER = REPO / "docker"
DOCKERFILE = DOCKER / "Dockerfile"
COMPOSE = DOCKER / "compose.yaml"
ENTRYPOINT = DOCKER / "entrypoint.sh"
EXE = str(Path(sys.executable).with_name("exotutor"))

SECRET_FILES = {
    "EXOTUTOR_SECRET_KEY_FILE": "EXOTUTOR_SECRET_KEY",
    "EXOTUTOR_DATABASE_PASSWORD_FILE": "PGPASSWORD",
}
"""What docker/entrypoint.sh reads (variable naming a file -> variable it sets)."""


def instructions() -> list[tuple[str, str]]:
    """The Dockerfile as (INSTRUCTION, arguments), continuation lines joined."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def dockerfile_env() -> dict[str, str]:
    env: dict[str, str] = {}
    for word, rest in instructions():
        if word == "ENV":
            for item in shlex.split(rest):
                key, _, value = item.partition("=")
                env[key] = value
    return env


def known_variables() -> set[str]:
    """Every EXOTUTOR_* variable something in the image reads."""
    fields = {f"EXOTUTOR_{name.upper()}" for name in Settings.model_fields}
    return fields | {DATA_DIR_ENV} | set(SECRET_FILES)


def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def substitute(value: str) -> str:
    """Compose's ``${NAME:-default}`` with nothing set: the default."""
    return re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", value)


def test_the_image_runs_the_readmes_serve_as_a_user_with_a_healthcheck() -> None:
    steps = instructions()
    words = [w for w, _ in steps]
    (cmd,) = [json.loads(r) for w, r in steps if w == "CMD"]
    assert cmd == ["exotutor", "serve"]
    assert "exotutor serve" in (REPO / "README.md").read_text()
    base = next(r for w, r in steps if w == "FROM")
    assert re.fullmatch(r"python:3\.1[1-9]-slim", base), base
    users = [r for w, r in steps if w == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert words.index("USER") > max(i for i, w in enumerate(words) if w == "RUN")
    (health,) = [r for w, r in steps if w == "HEALTHCHECK"]
    assert "/api/health" in health and "EXOTUTOR_PORT" in health
    (entry,) = [json.loads(r) for w, r in steps if w == "ENTRYPOINT"]
    assert entry == ["exotutor-entrypoint"]
    copies = [r.split()[0] for w, r in steps if w == "COPY"]
    for needed in ("controller", "sessions", "backend", "frontend", "pyproject.toml"):
        assert needed in copies, needed
        assert (REPO / needed).exists()


def test_the_healthcheck_command_is_valid_python() -> None:
    (health,) = [r for w, r in instructions() if w == "HEALTHCHECK"]
    argv = json.loads(health.split("CMD", 1)[1])
    assert argv[:2] == ["python", "-c"]
    compile(argv[2], "<healthcheck>", "exec")


def test_every_variable_the_files_set_is_a_setting_the_server_reads() -> None:
    known = known_variables()
    env = dockerfile_env()
    app = compose()["services"]["app"]["environment"]
    for where, names in (("Dockerfile", env), ("compose.yaml", app)):
        for name in names:
            if name.startswith("EXOTUTOR_"):
                assert name in known, f"{where} sets {name}, which nothing reads"
    # and the values parse as the server parses them (production, no default key allowed)
    values = {k: substitute(str(v)) for k, v in {**env, **app}.items() if k.startswith("EXOTUTOR_")}
    for file_var, target in SECRET_FILES.items():
        values.pop(file_var, None)
        if target.startswith("EXOTUTOR_"):
            values[target] = "k" * 32
    values.pop(DATA_DIR_ENV, None)
    old = dict(os.environ)
    try:
        os.environ.update(values)
        settings = Settings()
    finally:
        os.environ.clear()
        os.environ.update(old)
    settings.check_deployable()  # off loopback: TLS at the proxy, trusted hosts, the key
    assert settings.mode == "production" and settings.host == "0.0.0.0"
    assert settings.database_url == "postgresql+psycopg://exotutor@db:5432/exotutor"
    assert settings.viser_host == "127.0.0.1"  # the 3D view's own port is never published
    assert settings.behind_proxy and settings.host_names() == ["exotutor.hospital.example"]
    # the image alone, without compose's proxy and names, refuses to serve on the network
    image_only = {k: v for k, v in env.items() if k.startswith("EXOTUTOR_")}
    image_only.pop(DATA_DIR_ENV, None)
    bare = Settings(**{k.removeprefix("EXOTUTOR_").lower(): v for k, v in image_only.items()})
    problems = " ".join(bare.deployment_problems())
    for needed in ("EXOTUTOR_SECRET_KEY", "EXOTUTOR_TRUSTED_HOSTS", "EXOTUTOR_BEHIND_PROXY"):
        assert needed in problems, problems


def test_only_the_tls_proxy_publishes_ports_and_no_viser_port_anywhere() -> None:
    doc = compose()
    services = doc["services"]
    published = {name: s.get("ports", []) for name, s in services.items()}
    assert [n for n, p in published.items() if p] == ["proxy"], published
    assert sorted(str(p).split(":")[-1] for p in published["proxy"]) == ["443", "80"]
    text = COMPOSE.read_text() + DOCKERFILE.read_text()
    assert "8080" not in text and "VISER_HOST" not in text
    proxy, app = services["proxy"], services["app"]
    # the proxy's fixed address is the one the app believes forwarded headers from
    address = proxy["networks"]["front"]["ipv4_address"]
    assert app["environment"]["EXOTUTOR_BEHIND_PROXY"] == address
    subnet = doc["networks"]["front"]["ipam"]["config"][0]["subnet"]
    import ipaddress

    assert ipaddress.ip_address(address) in ipaddress.ip_network(subnet)
    assert doc["networks"]["back"]["internal"] is True  # the database is not on the front
    assert "back" in services["db"]["networks"] and "front" not in services["db"]["networks"]
    # the proxy mounts the hospital's certificate and a Caddyfile that uses it
    mounts = {v.split(":")[1]: v.split(":")[0] for v in proxy["volumes"]}
    assert mounts["/certs"] == "./certs" and (DOCKER / "certs").is_dir()
    caddyfile = (DOCKER / mounts["/etc/caddy/Caddyfile"]).read_text()
    assert "tls /certs/server.crt /certs/server.key" in caddyfile
    assert re.search(r"reverse_proxy app:8000\b", caddyfile)
    assert "8000" in [str(p) for p in app["expose"]]
    # the e-stop's door is routed by the proxy to the port the app's listener serves it on
    door = app["environment"]["EXOTUTOR_ESTOP_PORT"]
    assert door in [str(p) for p in app["expose"]]
    assert re.search(rf"handle /api/estop/direct \{{\s*reverse_proxy app:{door}\b", caddyfile)


def test_the_compose_file_wires_postgres_its_volume_and_the_secrets() -> None:
    doc = compose()
    db, app = doc["services"]["db"], doc["services"]["app"]
    assert db["image"].startswith("postgres:")
    assert "pgdata" in doc["volumes"]
    assert any(v.startswith("pgdata:/var/lib/postgresql/data") for v in db["volumes"])
    assert app["depends_on"]["db"]["condition"] == "service_healthy"
    assert app["build"]["dockerfile"] == "docker/Dockerfile"
    assert (DOCKER / app["build"]["context"] / app["build"]["dockerfile"]).resolve() == DOCKERFILE
    env = app["environment"]
    url = env["EXOTUTOR_DATABASE_URL"]
    assert url.startswith("postgresql+psycopg://") and "@db:" in url
    assert ":" not in url.split("//", 1)[1].split("@")[0], "no password in the URL"
    assert env["EXOTUTOR_MODE"] == "production"
    secrets = doc["secrets"]
    for file_var in SECRET_FILES:
        name = Path(env[file_var]).name
        assert env[file_var] == f"/run/secrets/{name}" and name in app["secrets"]
        assert name in secrets
    assert db["environment"]["POSTGRES_PASSWORD_FILE"] == "/run/secrets/db_password"
    assert db["environment"]["POSTGRES_USER"] in url and db["environment"]["POSTGRES_DB"] in url
    for secret in secrets.values():
        assert (DOCKER / secret["file"]).parent.is_dir()
    assert "EXPOSE 8000" in DOCKERFILE.read_text() and "ports" not in app


def test_the_entrypoint_turns_secret_files_into_variables(tmp_path: Path) -> None:
    key, password = tmp_path / "secret_key", tmp_path / "db_password"
    key.write_text("a-long-random-signing-key-0123456789\n")
    password.write_text("s3cret\n")
    env = {
        "PATH": os.environ["PATH"],
        "EXOTUTOR_SECRET_KEY_FILE": str(key),
        "EXOTUTOR_DATABASE_PASSWORD_FILE": str(password),
    }
    done = subprocess.run(
        ["sh", str(ENTRYPOINT), "env"], env=env, capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 0, done.stderr
    out = dict(line.split("=", 1) for line in done.stdout.splitlines() if "=" in line)
    assert out["EXOTUTOR_SECRET_KEY"] == "a-long-random-signing-key-0123456789"
    assert out["PGPASSWORD"] == "s3cret"
    assert "EXOTUTOR_SECRET_KEY_FILE" not in out
    env["EXOTUTOR_SECRET_KEY_FILE"] = str(tmp_path / "missing")
    done = subprocess.run(["sh", str(ENTRYPOINT), "true"], env=env, capture_output=True, text=True)
    assert done.returncode == 2 and "EXOTUTOR_SECRET_KEY_FILE" in done.stderr


@pytest.mark.skipif(sys.platform != "linux", reason="the image is Linux")
def test_the_build_step_compiles_the_numba_kernels_into_the_cache_dir(tmp_path: Path) -> None:
    (compile_step,) = [
        r for w, r in instructions() if w == "RUN" and r.startswith("exotutor simulate")
    ]
    command = compile_step.split("&&")[0].replace(">", " ").split()
    assert command[-1] == "/dev/null"
    cache = tmp_path / "numba"
    done = subprocess.run(
        [EXE, *command[1:-1]],
        env={**os.environ, "NUMBA_CACHE_DIR": str(cache)},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    json.loads(done.stdout)
    index = {p.name.split(".")[1].split("-")[0] for p in cache.rglob("*.nbi")}
    for kernel in ("rollout_cost", "mpc_solve", "forward_dynamics_terms"):
        assert kernel in index, sorted(index)
