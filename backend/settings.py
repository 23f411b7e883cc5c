"""Server settings, from the environment (prefix ``EXOTUTOR_``) or from arguments.

With no settings at all the server is a development instance: loopback only, the simulator,
SQLite in the data directory. The signing key of the login tokens then defaults to a
published value, which is refused anywhere a person could reach the server from the
network (``mode = production`` or a non-loopback host): a token signed with a known key
would let anyone move a joint.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from controller.errors import ConfigError

DEVELOPMENT_SECRET = "exotutor-development-secret-do-not-deploy"
"""The default signing key: good for a laptop, refused on a network (see module doc)."""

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
    secret_key: str = DEVELOPMENT_SECRET
    token_expiry_s: float = Field(default=8 * 3600.0, ge=60.0, le=7 * 24 * 3600.0)
    """Lifetime of a login token (default: a clinic shift)."""
    allowed_origins: list[str] = Field(default_factory=list)
    """Browser origins allowed by CORS besides the server's own (the dashboard is same-origin)."""
    viser_enabled: bool = True
    viser_host: str = "127.0.0.1"
    viser_port: int = Field(default=8080, ge=0, le=65535)
    """Port of the 3D leg view (0: any free port); viser steps to the next port if busy."""
    viewer_rate_hz: float = Field(default=30.0, ge=30.0, le=60.0)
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
    max_running_sessions: int = Field(default=4, ge=1, le=32)
    """Sessions whose loops may run at once (each is a process on its own core, ideally)."""

    @field_validator("secret_key")
    @classmethod
    def _secret_long_enough(cls, value: str) -> str:
        if len(value) < 16:
            raise ValueError("secret_key: at least 16 characters")
        return value

    def check_deployable(self) -> None:
        """Refuse a configuration that would be unsafe to serve.

        Raises:
            ConfigError: the default secret outside development on loopback.
        """
        if self.secret_key == DEVELOPMENT_SECRET and (
            self.mode != "development" or not is_loopback(self.host)
        ):
            raise ConfigError(
                "EXOTUTOR_SECRET_KEY: the default development key is only allowed in "
                "development mode on a loopback host; set a random key of at least 16 "
                f"characters (mode = {self.mode}, host = {self.host})"
            )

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
