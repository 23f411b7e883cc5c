"""``exotutor doctor``: what is wrong with this installation, in words an IT department acts on.

It reads the same ``EXOTUTOR_*`` settings the server would start with and checks, one line
each, OK, WARN or FAIL with what to do: the settings parse, the signing key, the trusted host
names, TLS, the database (reachable, migrated, writable), the e-stop latch file (writable),
the CAN interface where the plant is real drives (exists, up), the CAN interface of each
device of the store that has drives, real or emulated (``CAN NAME``: it can be opened with
python-can; a device wired to another server is checked there), real-time priority (can a
loop get ``SCHED_FIFO``), and the numba cache (writable). It changes nothing: no database is
created or migrated, no key generated, no latch written (a probe file is made and removed).

A FAIL means the server would refuse to start or would not work; a WARN, that it works
with less than it should (no real-time priority, a slow first session).
"""

from __future__ import annotations

import json
import os
import ssl
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from backend.settings import Settings, is_loopback

if TYPE_CHECKING:
    from sessions.models import Device

Status = Literal["OK", "WARN", "FAIL"]


@dataclass(frozen=True, slots=True)
class Check:
    """One check's verdict: its name, OK/WARN/FAIL, and what was found or what to do."""

    name: str
    status: Status
    message: str


def _probe_writable(directory: Path) -> str | None:
    """None if a file can be created in ``directory`` (or its first existing parent, where
    it would be created), else why not."""
    target = directory
    while not target.exists():
        if target.parent == target:
            return f"{directory}: no such directory"
        target = target.parent
    if not target.is_dir():
        return f"{target}: not a directory"
    try:
        fd, name = tempfile.mkstemp(prefix=".exotutor-doctor-", dir=target)
    except OSError as err:
        return f"{target}: not writable by this user ({err.strerror})"
    os.close(fd)
    os.unlink(name)
    return None


def _data_dir(settings: Settings) -> Path:
    from sessions.db import data_dir

    return Path(settings.data_dir) if settings.data_dir else data_dir()


def check_key(settings: Settings) -> Check:
    if settings.secret_key is not None:
        return Check("key", "OK", "an explicit signing key is set (EXOTUTOR_SECRET_KEY)")
    if settings.plant == "can" or not is_loopback(settings.host):
        return Check(
            "key",
            "FAIL",
            "no signing key: set EXOTUTOR_SECRET_KEY to a random string of at least 16 "
            "characters (e.g. `openssl rand -hex 32`), kept by the clinic",
        )
    return Check(
        "key",
        "OK",
        f"development on loopback: a generated key in {_data_dir(settings)} (set "
        "EXOTUTOR_SECRET_KEY before serving on the network)",
    )


def check_trusted_hosts(settings: Settings) -> Check:
    names = settings.host_names()
    if is_loopback(settings.host):
        shown = ", ".join(names) if names else "loopback names only"
        return Check("trusted hosts", "OK", f"loopback server: answers to {shown}")
    if not names or "*" in names:
        return Check(
            "trusted hosts",
            "FAIL",
            f"host = {settings.host} but EXOTUTOR_TRUSTED_HOSTS is not set: list the names "
            "the server is reached by, e.g. '[\"exotutor.hospital.example\"]'",
        )
    return Check("trusted hosts", "OK", "answers to " + ", ".join(names))


def check_tls(settings: Settings) -> Check:
    if settings.tls_cert is not None or settings.tls_key is not None:
        if settings.tls_cert is None or settings.tls_key is None:
            return Check(
                "TLS", "FAIL", "give both EXOTUTOR_TLS_CERT and EXOTUTOR_TLS_KEY (or neither)"
            )
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        try:
            context.load_cert_chain(settings.tls_cert, settings.tls_key)
        except (OSError, ssl.SSLError) as err:
            return Check(
                "TLS",
                "FAIL",
                f"EXOTUTOR_TLS_CERT = {settings.tls_cert}, EXOTUTOR_TLS_KEY = "
                f"{settings.tls_key}: cannot be loaded ({err}); give the PEM certificate "
                "(with its chain) and its matching private key, readable by this user",
            )
        return Check("TLS", "OK", f"the server's own certificate {settings.tls_cert}")
    if settings.behind_proxy is not None:
        return Check(
            "TLS",
            "OK",
            f"terminated by the reverse proxy at {settings.behind_proxy} (its forwarded "
            "headers only are believed)",
        )
    if is_loopback(settings.host):
        return Check("TLS", "OK", "loopback server: no TLS needed on this machine")
    return Check(
        "TLS",
        "FAIL",
        f"host = {settings.host} without encryption: set EXOTUTOR_TLS_CERT and "
        "EXOTUTOR_TLS_KEY, or EXOTUTOR_BEHIND_PROXY to the TLS proxy's address",
    )


def check_database(settings: Settings) -> Check:
    from sqlalchemy import text

    from sessions.db import current_revision, database_url, head_revision, make_engine
    from sessions.errors import StoreConfigError

    try:
        url = database_url(settings.database_url)
    except StoreConfigError as err:
        return Check("database", "FAIL", str(err))
    shown = url.render_as_string(hide_password=True)
    if url.get_backend_name() == "sqlite" and url.database:
        path = Path(url.database)
        if not path.exists():
            problem = _probe_writable(path.parent)
            if problem:
                return Check("database", "FAIL", f"{shown}: cannot be created: {problem}")
            return Check("database", "WARN", f"{shown}: none yet (created at the first start)")
        if not os.access(path, os.R_OK | os.W_OK):
            return Check(
                "database",
                "FAIL",
                f"{path}: not readable and writable by this user (fix its owner)",
            )
    try:
        engine = make_engine(url)
    except Exception as err:  # a driver that is not installed, a bad option
        return Check("database", "FAIL", f"{shown}: cannot be opened ({err})")
    try:
        try:
            revision = current_revision(engine)
        except Exception as err:
            return Check(
                "database",
                "FAIL",
                f"{shown}: not reachable ({type(err).__name__}: {str(err).splitlines()[0]}); "
                "check the address, the user, the password and the firewall",
            )
        head = head_revision()
        if revision != head:
            return Check(
                "database",
                "FAIL" if revision is not None else "WARN",
                f"{shown}: schema at {revision or 'nothing (empty)'}, this version needs "
                f"{head}: the server migrates it at its start (or `exotutor db upgrade`)",
            )
        try:
            with engine.connect() as conn, conn.begin() as tx:
                conn.execute(
                    text(
                        "INSERT INTO audit_log (at, actor, action, subject, details) "
                        "VALUES (CURRENT_TIMESTAMP, 'doctor', 'probe', '', '{}')"
                    )
                )
                tx.rollback()
        except Exception as err:
            return Check(
                "database",
                "FAIL",
                f"{shown}: reachable and migrated but not writable ({str(err).splitlines()[0]}); "
                "give the server's database user INSERT and UPDATE rights, or free the disk",
            )
        return Check("database", "OK", f"{shown}: reachable, migrated ({head}), writable")
    finally:
        engine.dispose()


def check_latch(settings: Settings) -> Check:
    from backend.estop import LATCH_FILE

    directory = _data_dir(settings)
    path = directory / LATCH_FILE
    problem = _probe_writable(directory)
    if problem:
        return Check(
            "latch file",
            "FAIL",
            f"{path}: the e-stop latch cannot be written ({problem}); make "
            "EXOTUTOR_DATA_DIR writable by the server's user",
        )
    if path.exists() and not os.access(path, os.R_OK | os.W_OK):
        return Check("latch file", "FAIL", f"{path}: not readable and writable by this user")
    return Check("latch file", "OK", f"{path}: writable")


def _socketcan_problem(channel: str, bitrate: int, named: str) -> str | None:
    """Why the SocketCAN network interface ``channel`` cannot carry the bus (None: it is
    there and up); ``named`` says where the channel was given."""
    net = Path("/sys/class/net") / channel
    if not net.exists():
        return (
            f"{named} = {channel}: no such network interface; check the CAN adapter and its "
            "driver (`ip link show`)"
        )
    state = (net / "operstate").read_text().strip() if (net / "operstate").exists() else "?"
    flags = int((net / "flags").read_text(), 16) if (net / "flags").exists() else 0
    if state not in ("up", "unknown") and not flags & 0x1:
        return (
            f"{channel} is {state}: bring it up at the bus's bitrate, e.g. `ip link set "
            f"{channel} up type can bitrate {bitrate}`"
        )
    return None


def check_can(settings: Settings) -> Check:
    if settings.plant != "can":
        return Check("CAN", "OK", f"plant = {settings.plant}: no CAN interface used")
    interface, channel = settings.can_interface, settings.can_channel
    if interface != "socketcan":
        return Check(
            "CAN",
            "WARN",
            f"plant = can over python-can interface {interface!r} (channel {channel}): not "
            "checked here; `exotutor can-check` runs the commissioning dry run",
        )
    problem = _socketcan_problem(channel, settings.can_bitrate, "EXOTUTOR_CAN_CHANNEL")
    if problem:
        return Check("CAN", "FAIL", problem)
    return Check("CAN", "OK", f"{channel} exists and is up")


def _devices_with_drives(settings: Settings) -> list[Device]:
    """The store's devices with drives (``can``, ``can-emulator``); none where the store
    cannot be read (the database check says why)."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from sessions.db import make_engine
    from sessions.models import Device

    try:
        engine = make_engine(settings.database_url)
    except Exception:
        return []
    try:
        with Session(engine) as db:  # read only: nothing is committed
            stmt = select(Device).where(Device.plant.in_(("can", "can-emulator")))
            return list(db.scalars(stmt.order_by(Device.name)))
    except Exception:  # unreachable, not migrated: the database check reports it
        return []
    finally:
        engine.dispose()


def check_device(settings: Settings, device: Device) -> Check:
    """Whether ``device``'s CAN interface can be opened from this machine."""
    from backend.devices import device_settings
    from controller.errors import ExotutorError
    from controller.hardware.network import open_bus
    from controller.hardware.settings import CanSettings

    name = f"CAN {device.name}"
    try:
        s = device_settings(settings, device)
    except ExotutorError as err:
        return Check(name, "FAIL", f"device {device.name}: its settings are refused ({err})")
    where = (
        f"device {device.name} ({'emulated drives' if s.plant == 'can-emulator' else 'drives'}"
        f"): interface {s.can_interface}, channel {s.can_channel}"
    )
    if device.owner_host is not None and device.owner_host != settings.own_name():
        return Check(
            name,
            "OK",
            f"{where}: wired to server {device.owner_host!r}, checked there "
            f"(this is {settings.own_name()!r})",
        )
    if s.can_interface == "socketcan":
        problem = _socketcan_problem(s.can_channel, s.can_bitrate, f"device {device.name} channel")
        if problem:
            return Check(name, "FAIL", problem)
    try:
        bus = open_bus(
            CanSettings(interface=s.can_interface, channel=s.can_channel, bitrate=s.can_bitrate)
        )
    except ExotutorError as err:
        return Check(
            name,
            "FAIL",
            f"{where}: cannot be opened ({err}); check that the CAN adapter is plugged in, "
            "its driver is installed and the server's user may use it, or correct the "
            f"device (`exotutor devices list`)",
        )
    bus.shutdown()
    return Check(
        name,
        "OK",
        f"{where}: opens (`exotutor devices check {device.name}` tests its drives)",
    )


def check_devices(settings: Settings) -> list[Check]:
    """One check per device with drives (none: none in the store, or no store)."""
    return [check_device(settings, d) for d in _devices_with_drives(settings)]


def check_realtime(settings: Settings) -> Check:
    priority = settings.loop_realtime_priority
    if priority == 0:
        return Check("real-time", "OK", "off (EXOTUTOR_LOOP_REALTIME_PRIORITY = 0)")
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "fork"):
        return Check("real-time", "WARN", f"{sys.platform}: no SCHED_FIFO; loops run unprioritised")
    pid = os.fork()
    if pid == 0:  # the child tries, so this process keeps its own scheduling
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            os._exit(0)
        except OSError:
            os._exit(1)
    _, status = os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) == 0:
        return Check("real-time", "OK", f"a loop can run under SCHED_FIFO at priority {priority}")
    import resource

    soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return Check(
        "real-time",
        "WARN",
        f"SCHED_FIFO {priority} refused (RLIMIT_RTPRIO = {soft}): the loops run under the normal "
        "scheduler and may miss deadlines on a busy machine; give the server's user "
        "CAP_SYS_NICE (docker: cap_add SYS_NICE) or an rtprio limit (limits.conf)",
    )


def check_numba_cache(_settings: Settings) -> Check:
    configured = os.environ.get("NUMBA_CACHE_DIR")
    if configured:
        problem = _probe_writable(Path(configured))
        if problem:
            return Check(
                "numba cache",
                "WARN",
                f"NUMBA_CACHE_DIR = {configured}: {problem}; every loop then compiles its "
                "kernels anew (seconds per start)",
            )
        return Check("numba cache", "OK", f"{configured}: writable")
    import controller

    package = Path(controller.__file__).resolve().parent
    if _probe_writable(package) is None:
        return Check("numba cache", "OK", f"beside the code ({package}): writable")
    return Check(
        "numba cache",
        "WARN",
        f"{package} is read-only and NUMBA_CACHE_DIR is not set: numba falls back to the "
        "user's home; set NUMBA_CACHE_DIR to a directory the server's user may write",
    )


CHECKS = (
    check_key,
    check_trusted_hosts,
    check_tls,
    check_database,
    check_latch,
    check_can,
    check_realtime,
    check_numba_cache,
)


def run_checks() -> list[Check]:
    """Every check against the settings of this environment (a settings error is one FAIL
    and the rest is not checked: nothing else can be trusted)."""
    from pydantic import ValidationError

    try:
        settings = Settings()
    except ValidationError as err:
        return [
            Check(
                "settings",
                "FAIL",
                "; ".join(
                    f"EXOTUTOR_{'.'.join(str(p) for p in e['loc']).upper()} = "
                    + str(e["msg"]).removeprefix("Value error, ")
                    for e in err.errors()
                ),
            )
        ]
    out = [
        Check(
            "settings", "OK", f"mode {settings.mode}, host {settings.host}, plant {settings.plant}"
        )
    ]
    for check in CHECKS:
        try:
            out.append(check(settings))
        except Exception as err:  # a check that cannot run is itself a finding
            out.append(Check(check.__name__.removeprefix("check_"), "FAIL", f"check failed: {err}"))
        if check is check_can:  # each device's own CAN after the installation's
            try:
                out += check_devices(settings)
            except Exception as err:
                out.append(Check("CAN devices", "FAIL", f"check failed: {err}"))
    return out


def main(json_out: bool = False) -> int:
    """Print every check; 1 if any failed, else 0."""
    checks = run_checks()
    if json_out:
        print(json.dumps([asdict(c) for c in checks], indent=2))
    else:
        for c in checks:
            print(f"{c.status:<4}  {c.name:<13}  {c.message}")
    return 1 if any(c.status == "FAIL" for c in checks) else 0
