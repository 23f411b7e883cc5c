"""Server settings, from the environment (prefix ``EXOTUTOR_``) or from arguments.

With no settings at all the server is a development instance: loopback only, the simulator,
SQLite in the data directory. No signing key is published anywhere: without
``EXOTUTOR_SECRET_KEY`` the server generates a random one, once, into its data directory
(``secret.key``, mode 0600), and a server that moves real drives (``plant = can``) refuses to
start without an explicit key (a key on the machine's disk is not the clinic's to rotate).

Off loopback (``host = 0.0.0.0`` or a network address) the server is a clinic's, on a
hospital network, and :meth:`Settings.check_deployable` refuses to serve it unless it is
safe: an explicit signing key, the host names it answers to (``EXOTUTOR_TRUSTED_HOSTS``),
and TLS, either its own (``EXOTUTOR_TLS_CERT``/``EXOTUTOR_TLS_KEY``) or a reverse proxy's
(``EXOTUTOR_BEHIND_PROXY``: the proxy's address, the only one whose forwarded headers are
believed). The 3D view has no login of its own: it listens on loopback only, always, and
the dashboard relays it behind the login.
"""

from __future__ import annotations

import ipaddress
import os
import secrets
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from controller.errors import ConfigError

SECRET_FILE = "secret.key"
SPOOL_DIR = "spool"
"""The loops' spools of every frame, in the data directory (:mod:`controller.runtime.spool`)."""

PLANT_KINDS = ("sim", "can", "can-emulator")


def is_loopback(host: str) -> bool:
    """Whether ``host`` only listens on this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """Everything the server is configured with (environment: ``EXOTUTOR_<NAME>``)."""

    model_config = SettingsConfigDict(env_prefix="EXOTUTOR_", extra="ignore")

    mode: Literal["development", "production"] = "development"
    database_url: str | None = None
    """SQLAlchemy URL; None: SQLite in ``EXOTUTOR_DATA_DIR`` (see :mod:`sessions.db`)."""
    data_dir: Path | None = None
    """Where the SQLite database, the e-stop latch and the generated signing key live (None:
    ``$XDG_DATA_HOME/exotutor``, see :func:`sessions.db.data_dir`)."""
    plant: Literal["sim", "can", "can-emulator"] = "sim"
    can_interface: str = "virtual"
    can_channel: str = "exotutor"
    can_bitrate: Literal[500_000, 1_000_000] = 500_000
    can_node_ids: dict[str, int] = Field(default_factory=dict)
    """Drive node id per actuated joint, e.g. ``{"knee": 2}`` (empty: the drive defaults)."""
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    secret_key: str | None = None
    """Signs the login tokens; None: a random key generated once into the data directory."""
    token_expiry_s: float = Field(default=8 * 3600.0, ge=60.0, le=7 * 24 * 3600.0)
    """Lifetime of a login token (default: a clinic shift)."""
    allowed_origins: list[str] = Field(default_factory=list)
    """Browser origins allowed by CORS besides the server's own (the dashboard is same-origin)."""
    viser_enabled: bool = True
    viser_host: str = "127.0.0.1"
    """Address of the 3D view's own port: loopback only (the dashboard relays it at
    ``/viewer/`` behind the login)."""
    viser_port: int = Field(default=8080, ge=0, le=65535)
    """Port of the 3D leg view (0: any free port); viser steps to the next port if busy."""
    viewer_rate_hz: float = Field(default=20.0, ge=10.0, le=60.0)
    link_loss_policy: Literal["hold", "ramp", "stop"] = "ramp"
    """What a session does when its controlling clients are gone (default per session)."""
    link_loss_timeout_s: float = Field(default=3.0, ge=0.5, le=120.0)
    """How long every controlling client may be silent before the policy runs."""
    link_loss_ramp_s: float = Field(default=5.0, ge=0.0, le=120.0)
    """Ramp time of the ``ramp`` policy, s (robot stiffness to transparent)."""
    loop_rate_hz: float = Field(default=200.0, ge=50.0, le=1000.0)
    stiffness_step_limit_nm_per_rad: float = Field(default=20.0, ge=0.0, le=500.0)
    """Largest live increase of a controller's stiffness in one change (a new kind's, or one
    asked for); a researcher raises it in steps. The MPC's own changes obey its rate limit."""
    loop_realtime_priority: int = Field(default=50, ge=0, le=99)
    """SCHED_FIFO priority of each loop process, 0: off (Linux, needs CAP_SYS_NICE; where it is not
    allowed the loop runs under the normal scheduler and says so in the log). A loop that
    preempts the web server keeps its deadlines on a busy machine; it sleeps most of each
    tick, so it cannot starve the rest."""
    torque_limit_nm: dict[str, float] = Field(default_factory=dict)
    """Installation limit of each joint's torque, N m (JSON, e.g. ``{"knee": 40}``; a joint
    not named: 60). Sent to the drives at bring-up; a session may only lower it."""
    velocity_limit_rad_s: float = Field(default=10.0, ge=0.1, le=100.0)
    """Installation limit of joint speed (a faster joint stops the session), rad/s."""
    stiffness_max_nm_per_rad: float = Field(default=300.0, ge=1.0, le=2000.0)
    """Installation limit of any controller's robot stiffness, N m/rad."""
    stale_ms: float = Field(default=50.0, ge=1.0, le=1000.0)
    """Installation limit of how long a session may go without a sensor reading before it
    stops, ms (a duration, the same at every loop rate; a scenario's ``safety.stale_ms`` may
    only lower it). docs/safety-and-intended-use.md says how the default was chosen."""
    rom_warn_margin_deg: float = Field(default=10.0, ge=0.0, le=90.0)
    rom_stop_margin_deg: float = Field(default=20.0, ge=0.1, le=90.0)
    """Range-of-motion margins past the task's range: assistance fades, then stops, deg."""
    live_changes_per_s: float = Field(default=5.0, ge=0.1, le=100.0)
    """Live parameter changes a session accepts per second (a burst of twice that);
    beyond it the API answers 429."""
    torque_envelope_growth_nm_per_s: float = Field(default=10.0, ge=0.1, le=1000.0)
    """After a live change, how fast the loop lets each joint's torque envelope grow, N m/s."""
    stiffness_growth_nm_per_rad_s: float = Field(default=40.0, ge=0.1, le=10000.0)
    """After a live change, how fast the loop lets the robot stiffness grow, N m/rad/s."""
    max_sockets_per_user: int = Field(default=16, ge=1, le=1000)
    """Telemetry sockets one user may hold open at once (4429 beyond)."""
    max_body_bytes: int = Field(default=1_048_576, ge=1024, le=64 * 1_048_576)
    """Largest request body, checked before it is read (413 beyond)."""
    allowed_hosts: list[str] = Field(default_factory=list)
    """Host names the server answers to (an empty list: loopback names and ``host``); the
    older name of ``trusted_hosts`` (both are read)."""
    trusted_hosts: list[str] = Field(default_factory=list)
    """Host names the server answers to, besides ``allowed_hosts`` (JSON list, e.g.
    ``["exotutor.hospital.example"]``); required off loopback (400 for any other name)."""
    tls_cert: Path | None = None
    tls_key: Path | None = None
    """The server's TLS certificate (PEM, with its chain) and private key: HTTPS and WSS
    from the server itself. Off loopback either these or ``behind_proxy``."""
    behind_proxy: str | None = None
    """Address of the reverse proxy that terminates TLS in front of the server (an IP, or
    several separated by commas); only its ``X-Forwarded-For``/``-Proto`` are believed."""
    warm_up_at_start: bool = True
    """Compile the loop's kernels (numba's cache) in the background when the server starts
    (where no standby loop does it)."""
    standby_loop: bool = True
    """Keep one loop process warmed up (at idle priority) ahead of the next start: a start
    then reaches its first tick in well under a second instead of seconds."""
    estop_door: bool = True
    """Serve the e-stop's own HTTP door from the e-stop listener process (``POST
    /api/estop/direct`` on ``estop_port``, :mod:`backend.estop_http`): the dashboard presses
    there, so no other traffic of the web server can delay a press."""
    estop_port: int = Field(default=0, ge=0, le=65535)
    """The door's TCP port on ``host`` (0: a free port, announced in ``GET /api/estop`` as
    ``direct_url``). A clinic fixes it (e.g. 8001) and opens it beside the server's port, or
    routes ``/api/estop/direct`` to it in its reverse proxy."""
    estop_at_parse: bool = True
    """Send a REST e-stop press from the HTTP parser, as its headers are read, before the
    event loop runs anything else for it (:mod:`backend.estop_parse`); off, it leaves from
    the outermost middleware. Off only to measure the difference."""
    max_running_sessions: int = Field(default=4, ge=1, le=32)
    """Sessions whose loops may run at once (each is a process on its own core, ideally)."""
    store_fault: Literal["continue", "pause"] = "continue"
    """What running sessions do while the store takes no writes (a full disk, a file made
    read-only, PostgreSQL stopped): ``continue`` (the default) walks on with assistance
    unchanged while recording is suspended (every frame waits in the loop's spool and is
    committed when the store is back; the loop's safety never depended on the store);
    ``pause`` pauses each running session at zero torque until someone resumes it."""

    server_name: str | None = Field(default=None, min_length=1, max_length=255)
    """This server's name among the servers that share one database (what a device's
    ``owner_host`` names; give each its own); None: the machine's host name."""
    public_url: str | None = Field(default=None, max_length=1024)
    """Where the other servers reach this one (e.g. ``https://ward1.hospital.example``), to
    send it the e-stop of its devices; None: ``http(s)://host:port`` (the machine's name for
    a wildcard host)."""
    peer_timeout_s: float = Field(default=1.0, ge=0.05, le=10.0)
    """Longest an e-stop waits for another server to answer the press it forwarded."""

    @field_validator("torque_limit_nm")
    @classmethod
    def _torque_limits(cls, value: dict[str, float]) -> dict[str, float]:
        for joint, limit in value.items():
            if joint not in ("hip", "knee", "ankle"):
                raise ValueError(
                    f"torque_limit_nm.{joint}: unknown joint; allowed: hip, knee, ankle"
                )
            if not (1.0 <= float(limit) <= 500.0):
                raise ValueError(f"torque_limit_nm.{joint} = {limit}: allowed range is 1-500 N m")
        return {j: float(v) for j, v in value.items()}

    @field_validator("viser_host")
    @classmethod
    def _viser_on_loopback(cls, value: str) -> str:
        if not is_loopback(value):
            raise ValueError(
                f"{value}: the 3D view has no login of its own, so it listens on this machine "
                "only; the dashboard shows it at /viewer/ behind the login. Remove the "
                "setting or set 127.0.0.1, and publish only the server's port"
            )
        return value

    @field_validator("behind_proxy")
    @classmethod
    def _proxy_addresses(cls, value: str | None) -> str | None:
        if value is None or not value.strip():
            return None
        for part in value.split(","):
            try:
                ipaddress.ip_network(part.strip(), strict=False)
            except ValueError:
                raise ValueError(
                    f"{part.strip()!r}: the proxy's IP address (or several, comma-separated), "
                    "e.g. 10.0.0.5"
                ) from None
        return ",".join(p.strip() for p in value.split(","))

    @field_validator("secret_key")
    @classmethod
    def _secret_long_enough(cls, value: str | None) -> str | None:
        if value is not None and len(value) < 16:
            raise ValueError("secret_key: at least 16 characters")
        return value

    def host_names(self) -> list[str]:
        """The names given in ``trusted_hosts`` and ``allowed_hosts`` (empty: none given)."""
        return list(dict.fromkeys([*self.allowed_hosts, *self.trusted_hosts]))

    def deployment_problems(self) -> list[str]:
        """What makes this configuration unsafe to serve, one sentence each (empty: none).

        Each names the setting and what to do, for the IT department that installs it.
        """
        problems = []
        exposed = not is_loopback(self.host)
        if self.secret_key is None and (self.plant == "can" or exposed):
            why = (
                "moves real drives (plant = can)"
                if self.plant == "can"
                else (f"listens on the network (host = {self.host})")
            )
            problems.append(
                f"EXOTUTOR_SECRET_KEY: a server that {why} needs an explicit random key of "
                "at least 16 characters (e.g. `openssl rand -hex 32`), kept by the clinic; "
                "it is never generated silently"
            )
        if (self.tls_cert is None) != (self.tls_key is None):
            problems.append(
                "EXOTUTOR_TLS_CERT and EXOTUTOR_TLS_KEY (--tls-cert, --tls-key): give both, "
                "the certificate file (PEM, with its chain) and its private key"
            )
        for name, path in (
            ("EXOTUTOR_TLS_CERT", self.tls_cert),
            ("EXOTUTOR_TLS_KEY", self.tls_key),
        ):
            if path is not None and not os.access(path, os.R_OK):
                problems.append(f"{name} = {path}: no such readable file")
        if exposed:
            if self.tls_cert is None and self.behind_proxy is None:
                problems.append(
                    f"TLS: host = {self.host} listens on the network without encryption; give "
                    "the server's certificate and key (EXOTUTOR_TLS_CERT and EXOTUTOR_TLS_KEY, "
                    "or --tls-cert/--tls-key), or put it behind a reverse proxy that "
                    "terminates TLS and name the proxy's address (EXOTUTOR_BEHIND_PROXY or "
                    "--behind-proxy)"
                )
            names = self.host_names()
            if not names or "*" in names:
                problems.append(
                    "EXOTUTOR_TRUSTED_HOSTS: a server on the network answers only to the host "
                    "names it is reached by; list them as JSON, e.g. "
                    "'[\"exotutor.hospital.example\"]' (the name in the certificate)"
                )
        return problems

    def check_deployable(self) -> None:
        """Refuse a configuration that would be unsafe to serve.

        Raises:
            ConfigError: every problem of :meth:`deployment_problems`, one per line (a CAN
                plant or a network address without an explicit signing key; on the network,
                no TLS and no proxy, or no trusted host names).
        """
        problems = self.deployment_problems()
        if problems:
            raise ConfigError("refusing to serve:\n  " + "\n  ".join(problems))

    def signing_key(self) -> str:
        """The key that signs login tokens: the configured one, or the data directory's
        generated one (created now, mode 0600, if there is none yet).

        Raises:
            ConfigError: no key where one is required (see :meth:`check_deployable`).
        """
        self.check_deployable()
        if self.secret_key is not None:
            return self.secret_key
        from sessions.db import data_dir

        directory = Path(self.data_dir) if self.data_dir else data_dir()
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / SECRET_FILE
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            if path.stat().st_mode & 0o077:
                os.chmod(path, 0o600)  # nobody else may read what signs the tokens
            key = path.read_text("utf-8").strip()
            if len(key) < 16:
                raise ConfigError(f"{path}: the generated key is damaged; delete it") from None
            return key
        key = secrets.token_urlsafe(48)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(key)
            fh.flush()
            os.fsync(fh.fileno())
        return key

    def own_name(self) -> str:
        """This server's name among its peers: ``server_name``, else the host name."""
        import socket

        return self.server_name or socket.gethostname()

    def own_url(self) -> str:
        """Where the other servers reach this one: ``public_url``, else the address served."""
        if self.public_url:
            return self.public_url.rstrip("/")
        import socket

        scheme = "https" if self.tls_cert is not None else "http"
        host = self.host if self.host not in ("0.0.0.0", "::", "") else socket.gethostname()
        host = f"[{host}]" if ":" in host else host
        return f"{scheme}://{host}:{self.port}"

    def spool_dir(self) -> Path:
        """Where the loop processes write their spools (the data directory's ``spool``)."""
        from sessions.db import data_dir

        return (Path(self.data_dir) if self.data_dir else data_dir()) / SPOOL_DIR

    def can_plant_options(self) -> dict[str, object]:
        """The CAN plant's options from these settings (``sim``: none)."""
        if self.plant == "sim":
            return {}
        options: dict[str, object] = {
            "interface": self.can_interface,
            "channel": self.can_channel,
            "bitrate": self.can_bitrate,
        }
        if self.can_node_ids:
            options["node_ids"] = dict(self.can_node_ids)
        return options
