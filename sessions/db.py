"""Where the store lives and how to open it: engines, the data directory, migrations.

* **Default**: an SQLite file, ``exotutor.sqlite3`` in the data directory
  (``$EXOTUTOR_DATA_DIR``, else ``$XDG_DATA_HOME/exotutor``, else
  ``~/.local/share/exotutor``). Every connection uses SQLite's rollback journal
  (``persist``) with ``synchronous = FULL`` (a committed transaction survives the process
  being killed and a power cut), no memory-mapped I/O, foreign keys on (SQLite's default is off) and a busy
  timeout. Not WAL: a WAL database's index is the memory-mapped ``-shm`` file, and a write
  through that mapping to a file the disk will not take (made read-only or immutable, a
  failing disk) is a SIGBUS that kills the whole server, e-stop included; with the rollback
  journal every read and write is a system call, whose failure is an exception
  (:data:`SQLITE_PRAGMAS`; docs/server.md, "When the store fails").
* **Any SQLAlchemy URL** from ``$EXOTUTOR_DATABASE_URL`` (a clinic's PostgreSQL server:
  ``postgresql://user:password@host/exotutor``; the ``psycopg`` driver is chosen for you).

:func:`open_database` is what an application calls at start: it upgrades an old database to
the current schema (Alembic) and marks the sessions that a dead process left running as
``interrupted``.
"""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import Session, sessionmaker

from sessions.errors import StoreConfigError
from sessions.store_health import StoreHealth, StoreStatus

if TYPE_CHECKING:
    from alembic.config import Config

DATABASE_URL_ENV = "EXOTUTOR_DATABASE_URL"
DATA_DIR_ENV = "EXOTUTOR_DATA_DIR"
SQLITE_FILENAME = "exotutor.sqlite3"
SQLITE_BUSY_TIMEOUT_MS = 5000
"""How long an SQLite connection waits for another writer's lock before failing."""
SQLITE_JOURNAL_MODE = "persist"
"""The rollback journal: no file of the store is memory-mapped, so a disk that refuses a write
gives an error, never a SIGBUS (WAL maps its ``-shm`` index into every process). ``persist``
keeps the ``-journal`` file between transactions (its header zeroed): a commit neither creates
nor deletes a file, which halves its cost against ``delete``."""
SQLITE_JOURNAL_LIMIT_BYTES = 16 * 1024 * 1024
"""The kept journal is cut back to this after a large transaction (a migration, say)."""
SQLITE_MIN_FREE_BYTES = 1024 * 1024
"""Below this much free space on its disk the store counts as full (:meth:`Database.probe`)."""
SQLITE_PRAGMAS = (
    f"PRAGMA journal_mode={SQLITE_JOURNAL_MODE}",
    f"PRAGMA journal_size_limit={SQLITE_JOURNAL_LIMIT_BYTES}",
    "PRAGMA mmap_size=0",  # reads by read(2): a truncated or vanished file cannot fault
    "PRAGMA synchronous=FULL",  # with the rollback journal, NORMAL may corrupt on power loss
    "PRAGMA foreign_keys=ON",
    f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}",
)
"""What every SQLite connection runs first (the server's, the command line's, the workers')."""

ALEMBIC_INI = Path(__file__).with_name("alembic.ini")


def data_dir() -> Path:
    """The directory of the default SQLite database (not created here)."""
    if os.environ.get(DATA_DIR_ENV):
        return Path(os.environ[DATA_DIR_ENV]).expanduser()
    xdg = os.environ.get("XDG_DATA_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".local" / "share"
    return base / "exotutor"


def database_url(url: str | URL | None = None) -> URL:
    """The URL to open: ``url``, else ``$EXOTUTOR_DATABASE_URL``, else the default SQLite file.

    ``postgresql://`` and ``postgres://`` URLs get the installed ``psycopg`` (v3) driver.

    Raises:
        StoreConfigError: a URL SQLAlchemy cannot parse.
    """
    source = "url"
    if url is None and os.environ.get(DATABASE_URL_ENV):
        url, source = os.environ[DATABASE_URL_ENV], DATABASE_URL_ENV
    if url is None:
        return make_url(f"sqlite:///{data_dir() / SQLITE_FILENAME}")
    try:
        parsed = make_url(url)
    except ArgumentError as err:
        raise StoreConfigError(
            f"{source} = {str(url)!r}: not a database URL; expected e.g. "
            "sqlite:////path/exotutor.sqlite3 or postgresql://user:password@host/exotutor"
        ) from err
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed


IMMEDIATE_OPTION = "exotutor_begin_immediate"
"""Execution option: on SQLite, begin with ``BEGIN IMMEDIATE`` (see :meth:`Database.transaction`)."""


def _configure_sqlite(engine: Engine) -> None:
    """The rollback journal, no mmap, foreign keys, busy timeout (:data:`SQLITE_PRAGMAS`); and
    transactions SQLAlchemy controls (BEGIN itself).

    A database an older version left in WAL mode is turned back to the rollback journal by
    the first connection that has it alone; a connection that finds it still in WAL (another
    process holds it open) refuses to be used: it would map the ``-shm`` file.

    pysqlite's own transaction handling starts transactions late and commits before DDL;
    with it disabled (``isolation_level = None``) and ``BEGIN`` emitted on SQLAlchemy's begin,
    a migration or a recorder batch is one real transaction (the documented SQLAlchemy recipe).
    """

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            for pragma in SQLITE_PRAGMAS:
                row = cursor.execute(pragma).fetchone()
                if pragma.startswith("PRAGMA journal_mode") and row is not None:
                    mode = str(row[0]).lower()
                    if mode not in (SQLITE_JOURNAL_MODE, "memory"):  # memory: :memory: DBs
                        raise sqlite3.OperationalError(
                            f"the database is in {mode} journal mode and another process "
                            "holds it open (an older exotutor?): it cannot be used safely "
                            "until that process ends"
                        )
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        immediate = conn.get_execution_options().get(IMMEDIATE_OPTION, False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


def make_engine(url: str | URL | None = None, **kwargs: Any) -> Engine:
    """An engine for ``url`` (see :func:`database_url`), configured for the store.

    For a file SQLite database the data directory is created.

    Raises:
        StoreConfigError: a URL that cannot be parsed.
    """
    parsed = database_url(url)
    if parsed.get_backend_name() == "sqlite":
        if parsed.database and parsed.database != ":memory:":
            Path(parsed.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        kwargs.setdefault("connect_args", {}).setdefault("timeout", SQLITE_BUSY_TIMEOUT_MS / 1000.0)
        engine = create_engine(parsed, **kwargs)
        _configure_sqlite(engine)
        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(parsed, **kwargs)


def alembic_config() -> Config:
    """The Alembic configuration shipped inside the package (``sessions/alembic.ini``)."""
    from alembic.config import Config  # Alembic loads only when a database is opened

    return Config(str(ALEMBIC_INI))


def head_revision() -> str:
    """The newest migration's revision id."""
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert head is not None
    return head


def current_revision(engine: Engine) -> str | None:
    """The revision the database is at (``None``: an empty database)."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Migrate the database to ``revision`` (one transaction; a no-op when already there).

    On SQLite, foreign keys are off while it runs and checked before it commits (SQLite's
    documented procedure for changing a table): a migration that rebuilds a table (Alembic's
    batch mode copies it and drops the old one) would otherwise cascade the drop into every
    child row, e.g. a patient's sessions.

    Raises:
        StoreConfigError: the migrated data breaks a foreign key (nothing is committed).
    """
    from alembic import command

    cfg = alembic_config()
    with engine.connect() as conn:
        sqlite = conn.dialect.name == "sqlite"
        raw: Any = conn.connection.dbapi_connection
        if sqlite:  # outside any transaction: inside one, SQLite ignores this pragma
            raw.execute("PRAGMA foreign_keys=OFF")
        try:
            with conn.begin():
                cfg.attributes["connection"] = conn
                command.upgrade(cfg, revision)
                if sqlite:
                    broken = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                    if broken:
                        raise StoreConfigError(
                            f"migration to {revision}: rows break foreign keys: {broken[:5]}"
                        )
        finally:
            if sqlite:
                raw.execute("PRAGMA foreign_keys=ON")


@dataclass
class Database:
    """An open store: the engine and the factory of ORM sessions bound to it."""

    engine: Engine
    sessionmaker: sessionmaker[Session]
    health: StoreHealth = field(default_factory=StoreHealth)
    """Whether the store takes writes now, as its writers last found it."""

    def __post_init__(self) -> None:
        self.health.add_listener(self._on_store_change)

    def _on_store_change(self, status: StoreStatus) -> None:
        """When the store is back, drop every pooled connection: one opened during the fault
        may never write again (SQLite opens a file it cannot write read-only, and such a
        connection stays so; a PostgreSQL connection from before a restart is dead)."""
        if status.available:
            self.engine.dispose()

    @classmethod
    def from_engine(cls, engine: Engine) -> Database:
        return cls(engine, sessionmaker(engine, expire_on_commit=False))

    @property
    def url(self) -> URL:
        return self.engine.url

    def session(self) -> Session:
        """A new ORM session; the caller commits (or use :meth:`transaction`)."""
        return self.sessionmaker()

    @contextmanager
    def transaction(self) -> Iterator[Session]:
        """An ORM session whose work is committed on success and rolled back on error.

        On SQLite it takes the write lock at the start (``BEGIN IMMEDIATE``, waiting up to the
        busy timeout): a transaction that reads and then writes would otherwise fail at once
        with "database is locked" whenever another writer (the recorder) committed in between.
        Long reads (reports) belong in :meth:`session`, which does not lock out the writer.
        """
        with self.sessionmaker() as db, db.begin():
            if self.engine.dialect.name == "sqlite":
                db.connection(execution_options={IMMEDIATE_OPTION: True})
            yield db

    def probe(self) -> None:
        """One small write, committed: raises when the store does not take writes now.

        It rewrites the schema's revision with its own value (one row, nothing changes):
        enough to meet a file the disk will not write, a writer holding the lock past the
        busy timeout, or a database server that is down; an SQLite file's disk is checked
        for free space first (a full disk still takes a write that fits in pages the file
        holds). The server's
        :class:`~sessions.store_health.StoreWatch` calls it between writes.
        """
        self._check_free_space()
        with self.engine.begin() as conn:
            conn.exec_driver_sql("UPDATE alembic_version SET version_num = version_num")

    def _check_free_space(self) -> None:
        """An SQLite file's disk with less than :data:`SQLITE_MIN_FREE_BYTES` free is full:
        a one-row rewrite fits in pages the file and its kept journal already hold, the
        recorder's next batch does not."""
        url = self.engine.url
        if url.get_backend_name() != "sqlite" or not url.database or url.database == ":memory:":
            return
        directory = Path(url.database).expanduser().parent
        try:
            fs = os.statvfs(directory)
        except OSError:
            return  # the write below says what is wrong
        blocks = fs.f_bfree if os.geteuid() == 0 else fs.f_bavail  # root may use the reserve
        free = blocks * fs.f_frsize
        if free < SQLITE_MIN_FREE_BYTES:
            raise sqlite3.OperationalError(
                f"database or disk is full ({free // 1024} KiB free in {directory})"
            )

    def close(self) -> None:
        """Close every pooled connection (idempotent)."""
        self.engine.dispose()

    def __enter__(self) -> Database:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def open_database(
    url: str | URL | None = None,
    *,
    migrate: bool = True,
    recover: bool = True,
    spool_dir: str | Path | None = None,
) -> Database:
    """Open the store as an application does at start.

    Args:
        url: see :func:`database_url`; ``None`` reads ``$EXOTUTOR_DATABASE_URL``.
        migrate: upgrade the schema to the newest revision first.
        recover: mark sessions left ``running``/``paused`` by a dead process ``interrupted``
            (:func:`sessions.repository.mark_interrupted`); their data is kept.
        spool_dir: with ``recover``, first import the uncommitted tail of every loop spool in
            this directory (:func:`sessions.spool_import.import_spools`): such a session is
            marked ``interrupted`` with the exact span its spool held.

    Raises:
        StoreConfigError: a URL that cannot be parsed.
        sqlalchemy.exc.OperationalError: the database cannot be reached.
    """
    from sessions.repository import mark_interrupted  # repository imports this module

    database = Database.from_engine(make_engine(url))
    if migrate:
        upgrade(database.engine)
    if recover:
        if spool_dir is not None:
            from sessions.spool_import import import_spools

            import_spools(database, spool_dir)
        with database.transaction() as db:
            mark_interrupted(db)
    return database
