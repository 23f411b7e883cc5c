"""A deployment that is safe by default: ``exotutor serve`` off loopback refuses to start without
TLS (its own or a named proxy's), trusted host names and an explicit key, and says what to
do; the 3D view never listens beyond loopback; over TLS every answer carries HSTS; forwarded
headers are believed from the named proxy only.

The refusals are checked on the real command: they come before anything binds (no port is
taken, nothing is written), so ``--host 0.0.0.0`` is safe to try here. The one test that
really serves beyond loopback does it inside a network namespace with only ``lo``
(``unshare -n``), so nothing leaves this machine.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import httpx
import pytest
from pydantic import ValidationError

from backend.devserver import EXOTUTOR, free_port, start_server, stop_server
from backend.settings import Settings

KEY = "k" * 32


def serve(tmp: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    """``exotutor serve`` with a clean environment and its data in ``tmp``."""
    clean = {k: v for k, v in os.environ.items() if not k.startswith("EXOTUTOR_")}
    return subprocess.run(
        [EXOTUTOR, "serve", "--port", str(free_port()), *args],
        env={**clean, "EXOTUTOR_DATA_DIR": str(tmp / "data"), **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


def refused(done: subprocess.CompletedProcess[str]) -> str:
    assert done.returncode == 2, (done.returncode, done.stdout, done.stderr)
    assert "Uvicorn running" not in done.stderr  # refused before binding
    return " ".join(done.stderr.split())  # the console wraps long lines


@pytest.fixture(scope="module")
def certificate(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    where = tmp_path_factory.mktemp("tls")
    cert, key = where / "server.crt", where / "server.key"
    subprocess.run(
        [
            "openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
            "-subj", "/CN=exotutor.test", "-keyout", str(key), "-out", str(cert),
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )  # fmt: skip
    return cert, key


def test_on_the_network_without_anything_it_names_every_missing_setting(tmp_path: Path) -> None:
    text = refused(serve(tmp_path, "--host", "0.0.0.0"))
    for needed in ("EXOTUTOR_SECRET_KEY", "EXOTUTOR_TRUSTED_HOSTS", "EXOTUTOR_TLS_CERT"):
        assert needed in text, text
    assert "--behind-proxy" in text and "--tls-cert" in text and "openssl rand" in text
    assert not (tmp_path / "data" / "secret.key").exists()  # no key generated silently


def test_without_tls_or_a_proxy_it_refuses(tmp_path: Path) -> None:
    text = refused(
        serve(
            tmp_path,
            "--host",
            "0.0.0.0",
            EXOTUTOR_SECRET_KEY=KEY,
            EXOTUTOR_TRUSTED_HOSTS='["exotutor.test"]',
        )
    )
    assert "TLS: host = 0.0.0.0 listens on the network without encryption" in text
    assert "EXOTUTOR_BEHIND_PROXY" in text and "EXOTUTOR_TRUSTED_HOSTS" not in text


def test_without_trusted_hosts_it_refuses_even_with_tls(certificate: tuple[Path, Path]) -> None:
    cert, key = certificate
    base = {"host": "0.0.0.0", "tls_cert": cert, "tls_key": key, "secret_key": KEY}
    (problem,) = Settings(**base).deployment_problems()  # type: ignore[arg-type]
    assert problem.startswith("EXOTUTOR_TRUSTED_HOSTS:")
    # '*' is no list of names
    (problem,) = Settings(**base, trusted_hosts=["*"]).deployment_problems()  # type: ignore[arg-type]
    assert problem.startswith("EXOTUTOR_TRUSTED_HOSTS:")
    assert Settings(**base, trusted_hosts=["exotutor.test"]).deployment_problems() == []  # type: ignore[arg-type]
    proxied = {"host": "0.0.0.0", "secret_key": KEY, "trusted_hosts": ["exotutor.test"]}
    assert Settings(**proxied, behind_proxy="10.0.0.5").deployment_problems() == []  # type: ignore[arg-type]


def test_half_a_certificate_a_bad_proxy_and_an_open_3d_view_are_refused(tmp_path: Path) -> None:
    problems = Settings(tls_cert=tmp_path / "missing.crt").deployment_problems()
    assert "give both" in problems[0] and "missing.crt: no such readable file" in problems[1]
    with pytest.raises(ValidationError, match="the proxy's IP address"):
        Settings(behind_proxy="the-proxy")
    text = refused(serve(tmp_path, EXOTUTOR_VISER_HOST="0.0.0.0"))  # even on loopback
    assert "EXOTUTOR_VISER_HOST = 0.0.0.0" in text and "/viewer/" in text


def test_behind_a_proxy_only_the_proxys_forwarded_headers_count(tmp_path: Path) -> None:
    server = start_server(tmp_path, {"EXOTUTOR_BEHIND_PROXY": "127.0.0.2"})
    try:
        url = f"{server.base_url}/api/health"
        forwarded = {"X-Forwarded-Proto": "https", "X-Forwarded-For": "10.1.2.3"}
        # from anyone else (127.0.0.1): ignored, plain HTTP, no HSTS
        r = httpx.get(url, headers=forwarded)
        assert r.status_code == 200 and "strict-transport-security" not in r.headers
        # from the proxy's address: the request came over HTTPS, HSTS goes back
        proxy = httpx.HTTPTransport(local_address="127.0.0.2")
        with httpx.Client(transport=proxy) as client:
            r = client.get(url, headers=forwarded)
        assert r.status_code == 200
        assert r.headers["strict-transport-security"].startswith("max-age=")
    finally:
        stop_server(server)


CLIENT = """
import sys, time, httpx
port = int(sys.argv[1])
url = f"https://127.0.0.1:{port}/api/health"
deadline = time.monotonic() + 90
while True:
    try:
        r = httpx.get(url, headers={"Host": "exotutor.test"}, verify=False, timeout=2)
        break
    except httpx.HTTPError:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.3)
print("own", r.status_code, r.headers.get("strict-transport-security"))
r = httpx.get(url, headers={"Host": "evil.example"}, verify=False)
print("evil", r.status_code)
try:
    httpx.get(f"http://127.0.0.1:{port}/api/health", headers={"Host": "exotutor.test"})
    print("plain answered")
except httpx.HTTPError:
    print("plain refused")
"""


@pytest.mark.skipif(
    sys.platform != "linux" or shutil.which("unshare") is None, reason="needs unshare -n"
)
def test_on_the_network_with_tls_it_serves_https_hsts_and_only_its_names(
    tmp_path: Path, certificate: tuple[Path, Path]
) -> None:
    cert, key = certificate
    port = free_port()
    client = tmp_path / "client.py"
    client.write_text(CLIENT)
    script = textwrap.dedent(
        f"""
        ip link set lo up
        {EXOTUTOR} serve --host 0.0.0.0 --port {port} --tls-cert {cert} --tls-key {key} \
            --log-level warning > {tmp_path / "server.log"} 2>&1 &
        server=$!
        {sys.executable} {client} {port}
        status=$?
        kill $server; wait $server
        exit $status
        """
    )
    clean = {k: v for k, v in os.environ.items() if not k.startswith("EXOTUTOR_")}
    env = {
        **clean,
        "EXOTUTOR_DATA_DIR": str(tmp_path / "data"),
        "EXOTUTOR_SECRET_KEY": KEY,
        "EXOTUTOR_TRUSTED_HOSTS": '["exotutor.test"]',
        "EXOTUTOR_VISER_PORT": "0",
        "EXOTUTOR_STANDBY_LOOP": "false",
        "EXOTUTOR_WARM_UP_AT_START": "false",
    }
    done = subprocess.run(
        ["unshare", "-n", "sh", "-c", script],
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    if done.returncode != 0 and "unshare failed" in done.stderr:
        pytest.skip(f"no network namespace here: {done.stderr.strip()}")
    log = (tmp_path / "server.log").read_text() if (tmp_path / "server.log").exists() else ""
    assert done.returncode == 0, (done.stdout, done.stderr, log)
    lines = dict(line.split(" ", 1) for line in done.stdout.splitlines())
    status, hsts = lines["own"].split(" ", 1)
    assert status == "200" and hsts.startswith("max-age=")
    assert lines["evil"] == "400"  # a name the server does not answer to
    assert lines["plain"] == "refused"  # no plain HTTP on the TLS port
