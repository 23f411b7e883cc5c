"""The store's commands, registered on the one ``exotutor`` Typer application.

``backend.cli`` (the composition root) imports this module; ``controller`` never does.

* ``exotutor report SESSION_ID --format pdf|csv|json [--out FILE] [--table metrics|telemetry]
  [--technical]``
* ``exotutor export SESSION_ID --format mcap --out FILE``
* ``exotutor replay SESSION_ID [--alpha A] [--beta B] [--controller KIND] [--json] [--plot FILE]``
* ``exotutor progress PATIENT_CODE [--json]``
* ``exotutor patients add|list|delete``, ``exotutor sessions list|simulate``
* ``exotutor db info|upgrade``
* ``exotutor users add NAME --role therapist|researcher|admin [--site SITE]… [--password-stdin]``,
  ``users list``, ``users disable|enable|passwd NAME``, ``users role NAME --role R`` (every
  change audited, the actor being the operating-system user)
* ``exotutor sites add|list`` and ``users sites``: :mod:`sessions.sites_cli`
"""

import getpass
import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ExotutorError
from sessions import sites_cli
from sessions.sites_cli import SiteOption, cli_actor, parse_membership

if TYPE_CHECKING:
    from sessions.db import Database


@contextmanager
def store() -> Iterator["Database"]:
    """The store as the application opens it (migrated, dead sessions marked); errors exit 2."""
    from sqlalchemy.exc import SQLAlchemyError

    from sessions.db import open_database
    from sessions.errors import StoreConfigError

    try:
        database = open_database()
    except ExotutorError as err:
        raise fail(err) from None
    except SQLAlchemyError as err:
        raise fail(
            StoreConfigError(f"database {_safe_url(None)}: {err.__class__.__name__}: {err}")
        ) from None
    try:
        yield database
    finally:
        database.close()


def _safe_url(database: "Database | None") -> str:
    from sessions.db import database_url

    url = database.url if database is not None else database_url()
    return url.render_as_string(hide_password=True)


def report(
    session_id: Annotated[
        int, typer.Argument(help="The session's id (see `exotutor sessions list`).")
    ],
    format: Annotated[str, typer.Option("--format", "-f", help="pdf, csv or json.")] = "pdf",
    out: Annotated[
        Path | None,
        typer.Option(
            help="Output file; default session-ID.pdf for pdf, standard output otherwise."
        ),
    ] = None,
    table: Annotated[
        str, typer.Option(help="For csv: metrics (per step, sub-phase, joint) or telemetry (raw).")
    ] = "metrics",
    identifiable: Annotated[
        bool,
        typer.Option(
            help="Include birth year, body size, notes and user names (pseudonymous by default)."
        ),
    ] = False,
    technical: Annotated[
        bool,
        typer.Option(
            help="For pdf: the technical report (every plot, every change and event) instead "
            "of the two-page clinical one."
        ),
    ] = False,
) -> None:
    """Report one session: the clinical PDF (two pages) or the technical one, a CSV of metrics
    or telemetry, or a JSON summary."""
    from sessions import reports
    from sessions.errors import StoreConfigError
    from sessions.repository import get_session

    try:
        if format not in reports.FORMATS:
            raise StoreConfigError(
                f"--format {format!r}: allowed values are {', '.join(reports.FORMATS)}"
            )
        if table not in reports.CSV_TABLES:
            raise StoreConfigError(
                f"--table {table!r}: allowed values are {', '.join(reports.CSV_TABLES)}"
            )
    except ExotutorError as err:
        raise fail(err) from None
    with store() as database, database.session() as db:
        try:
            get_session(db, session_id)  # before any file is created
            if format == "pdf":
                path = out or Path(f"session-{session_id}.pdf")
                with ERR_CONSOLE.status("drawing the report"):
                    pages = reports.write_pdf(
                        db, session_id, path, identifiable=identifiable, technical=technical
                    )
                ERR_CONSOLE.print(f"{pages} pages written to {path}", highlight=False)
                return
            stream = sys.stdout if out is None else out.open("w", newline="", encoding="utf-8")
            try:
                if format == "json":
                    reports.write_json(db, session_id, stream, identifiable=identifiable)
                elif table == "metrics":
                    reports.write_metrics_csv(db, session_id, stream)
                else:
                    reports.write_telemetry_csv(db, session_id, stream)
            finally:
                if out is not None:
                    stream.close()
        except ExotutorError as err:
            raise fail(err) from None


EXPORT_FORMATS = ("mcap",)


def export(
    session_id: Annotated[
        int, typer.Argument(help="The session's id (see `exotutor sessions list`).")
    ],
    format: Annotated[str, typer.Option("--format", "-f", help="mcap.")] = "mcap",
    out: Annotated[Path | None, typer.Option(help="Output file; default session-ID.mcap.")] = None,
) -> None:
    """Export a session's telemetry for Foxglove, Rerun or PlotJuggler (MCAP, JSON channels)."""
    from sessions.errors import StoreConfigError
    from sessions.mcap_export import export_mcap
    from sessions.repository import get_session

    if format not in EXPORT_FORMATS:
        raise fail(
            StoreConfigError(f"--format {format!r}: allowed values are {', '.join(EXPORT_FORMATS)}")
        )
    path = out or Path(f"session-{session_id}.{format}")
    with store() as database, database.session() as db:
        try:
            get_session(db, session_id)  # before any file is created
            with ERR_CONSOLE.status("writing MCAP"):
                summary = export_mcap(db, session_id, path)
        except ExotutorError as err:
            raise fail(err) from None
    ERR_CONSOLE.print(
        f"{summary.frames} frames, {sum(summary.messages.values())} messages on "
        f"{len(summary.messages)} channels written to {path}",
        highlight=False,
    )


def replay(
    session_id: Annotated[
        int, typer.Argument(help="The session's id (see `exotutor sessions list`).")
    ],
    alpha: Annotated[
        float | None,
        typer.Option(help="Weight of squared tracking error, 1/rad^2 (default: as recorded)."),
    ] = None,
    beta: Annotated[
        float | None,
        typer.Option(help="Weight of squared robot torque, 1/(N m)^2 (default: as recorded)."),
    ] = None,
    controller: Annotated[
        str | None,
        typer.Option(help="Controller kind to replay with (default: the session's)."),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[
        Path | None,
        typer.Option(help="Draw recorded and predicted E_RMS and stiffness per step (.png/.pdf)."),
    ] = None,
) -> None:
    """What-if: re-simulate a recorded session (its patient, step by step) under other
    weights or another controller; predicted metrics beside the recorded ones."""
    from rich.table import Table

    from sessions.replay import plan_replay, plot_replay, run_replay

    with store() as database, database.session() as db:
        try:
            plan = plan_replay(db, session_id, alpha=alpha, beta=beta, controller=controller)
        except ExotutorError as err:
            raise fail(err) from None
    try:
        with ERR_CONSOLE.status(f"replaying {plan.steps} steps"):
            out = run_replay(plan)
        if plot is not None:
            plot_replay(out, str(plot))
    except (ExotutorError, ValueError) as err:
        raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(out, indent=2))
        return
    rec = out["recorded"]
    table = Table(
        title=f"session {session_id}: last {out['metrics_last_steps']} of {out['steps']} steps, "
        "actuated joints (seed 002 eqs. 5.1-5.3)"
    )
    for col in ("metric", "recorded", "replay", "change"):
        table.add_column(col, justify="right")
    table.add_row(
        "controller",
        f"{rec['controller']} α={rec.get('alpha')} β={rec.get('beta')}",
        f"{out['controller']} α={out['alpha']} β={out['beta']}",
        "",
    )
    for key, label in (
        ("e_rms_deg", "E_RMS (deg)"),
        ("tau_user_rms_nm", "τ_user RMS (N m)"),
        ("tau_robot_rms_nm", "τ_robot RMS (N m)"),
    ):
        r, p, c = rec["metrics"][key], out["predicted"]["metrics"][key], out["change"][key]
        table.add_row(
            label,
            "—" if r is None else f"{r:.3f}",
            f"{p:.3f}",
            "—" if c is None else f"{c:+.3f}",
        )
    Console().print(table)
    if plot is not None:
        ERR_CONSOLE.print(f"plot written to {plot}", highlight=False)


def progress(
    patient: Annotated[str, typer.Argument(help="The patient's pseudonymous code.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """A patient's progress: per-session means per joint, trend per week, last vs previous."""
    from rich.table import Table

    from sessions.progress import patient_progress
    from sessions.repository import get_patient

    with store() as database, database.session() as db:
        try:
            result = patient_progress(db, get_patient(db, patient))
        except ExotutorError as err:
            raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(result.as_dict(), indent=2))
        return
    console = Console()
    table = Table(title=f"patient {patient}: means per session")
    for col in (
        "session",
        "started",
        "state",
        "joint",
        "steps",
        "E_RMS (deg)",
        "τ_user RMS (N m)",
        "τ_robot RMS (N m)",
        "K_robot (N m/rad)",
    ):
        table.add_column(col, justify="right")
    for s in result.sessions:
        for joint, m in s.joints.items():
            table.add_row(
                str(s.session_id),
                "" if s.started_at is None else s.started_at.strftime("%Y-%m-%d %H:%M"),
                s.state,
                joint,
                str(m.steps),
                *(
                    ("—" if v is None else f"{v:.3f}")
                    for v in (
                        m.e_rms_deg,
                        m.tau_user_rms_nm,
                        m.tau_robot_rms_nm,
                        m.robot_stiffness_nm_per_rad,
                    )
                ),
            )
    console.print(table)
    for joint, trends in result.trend_per_week.items():
        slopes = ", ".join(f"{k} {v:+.3g}/week" for k, v in trends.items() if v is not None)
        if slopes:
            console.print(f"{joint} trend: {slopes}", highlight=False)


def patients_add(
    code: Annotated[str, typer.Argument(help="Pseudonymous code (never a name).")],
    birth_year: Annotated[int | None, typer.Option(help="Year of birth.")] = None,
    side: Annotated[str, typer.Option(help="Affected side: left, right, both, none.")] = "none",
    notes: Annotated[str, typer.Option(help="Impairment notes.")] = "",
    height: Annotated[float | None, typer.Option(help="Height, m.")] = None,
    mass: Annotated[float | None, typer.Option(help="Mass, kg.")] = None,
    site: Annotated[
        str | None, typer.Option(help="The patient's site (default: the only site there is).")
    ] = None,
) -> None:
    """Add a patient to a site."""
    from sessions.repository import create_patient
    from sessions.sites import get_site

    with store() as database:
        try:
            with database.transaction() as db:
                p = create_patient(
                    db,
                    code,
                    site_id=None if site is None else get_site(db, site, "--site").id,
                    birth_year=birth_year,
                    affected_side=side,
                    impairment_notes=notes,
                    height_m=height,
                    mass_kg=mass,
                )
                pid = p.id
        except ExotutorError as err:
            raise fail(err) from None
    typer.echo(f"patient {code} added (id {pid})")


def patients_list() -> None:
    """List patients by code with their number of sessions."""
    from rich.table import Table
    from sqlalchemy import select

    from sessions.models import Patient

    with store() as database, database.session() as db:
        table = Table()
        for col in ("code", "sessions", "since"):
            table.add_column(col)
        for p in db.scalars(select(Patient).order_by(Patient.code)):
            table.add_row(p.code, str(len(p.sessions)), p.created_at.strftime("%Y-%m-%d"))
    Console().print(table)


def patients_delete(
    code: Annotated[str, typer.Argument(help="The patient's code.")],
    confirm: Annotated[
        str | None, typer.Option(help="Repeat the code to confirm (asked for when omitted).")
    ] = None,
    actor: Annotated[str | None, typer.Option(help="Who deletes (default: the OS user).")] = None,
) -> None:
    """Delete a patient and all their sessions (asks for confirmation; keeps an audit record)."""
    from sessions.errors import StoreConfigError
    from sessions.repository import delete_patient

    if confirm is None:
        if not sys.stdin.isatty():
            raise fail(
                StoreConfigError(
                    f"deleting patient {code!r}: give --confirm {code} (no terminal to ask on)"
                )
            )
        confirm = typer.prompt(
            f"This deletes patient {code} and all their sessions. Type the code to confirm"
        )
    with store() as database:
        try:
            with database.transaction() as db:
                record = delete_patient(db, code, confirm=confirm, actor=actor or getpass.getuser())
                details = dict(record.details)
        except ExotutorError as err:
            raise fail(err) from None
    typer.echo(f"patient {code} deleted with {details['sessions']} session(s); audit record kept")


def sessions_list(
    patient: Annotated[str | None, typer.Option(help="Only this patient's sessions.")] = None,
) -> None:
    """List sessions: id, patient, state, start, controller, frames."""
    from rich.table import Table

    from sessions.repository import get_patient, list_sessions

    with store() as database, database.session() as db:
        try:
            rows = list_sessions(db, get_patient(db, patient) if patient else None)
        except ExotutorError as err:
            raise fail(err) from None
        table = Table()
        for col in ("id", "patient", "state", "started", "controller", "frames", "dropped"):
            table.add_column(col)
        for s in rows:
            table.add_row(
                str(s.id),
                s.patient.code,
                s.state,
                "" if s.started_at is None else s.started_at.strftime("%Y-%m-%d %H:%M"),
                s.controller_kind,
                str(s.recorded_frames),
                str(s.dropped_frames),
            )
    Console().print(table)


def sessions_simulate(
    scenario: Annotated[
        Path | None, typer.Argument(help="Scenario TOML file; defaults without one.")
    ] = None,
    patient: Annotated[str, typer.Option(help="The patient's code (must exist).")] = ...,  # type: ignore[assignment]
    steps: Annotated[int | None, typer.Option(help="Number of steps (swing phases).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of every random draw.")] = None,
) -> None:
    """Simulate a session for a patient and store it (telemetry, metrics), completed."""
    from controller.cli.simulate import run_with_progress
    from controller.sim.scenario import load_scenario
    from controller.sim.simulator import Simulator
    from sessions.repository import get_patient, transition
    from sessions.simulation import create_simulated_session, record_simulation

    overrides: dict[str, object] = {
        k: v for k, v in (("steps", steps), ("seed", seed)) if v is not None
    }
    with store() as database:
        try:
            sc = load_scenario(scenario, overrides)
            controller = sc.make_controller()
            with database.transaction() as db:
                session = create_simulated_session(db, get_patient(db, patient), sc)
                transition(db, session.id, "running")
                session_id = session.id
            result = run_with_progress(Simulator(sc.setup, controller), sc.steps)
            with database.transaction() as db:
                frames = record_simulation(
                    db,
                    session_id,
                    result,
                    robot_damping_nms_per_rad=getattr(controller, "damping_nms_per_rad", None),
                )
                transition(db, session_id, "completed", reason="simulation finished")
        except ExotutorError as err:
            raise fail(err) from None
    typer.echo(f"session {session_id} recorded: {result.steps} steps, {frames} frames")


def db_info() -> None:
    """Where the database is and which schema revision it has."""
    from sessions.db import current_revision, data_dir, head_revision

    with store() as database:
        typer.echo(f"url: {_safe_url(database)}")
        typer.echo(f"data directory (default SQLite): {data_dir()}")
        typer.echo(f"revision: {current_revision(database.engine)} (newest: {head_revision()})")


def db_upgrade() -> None:
    """Upgrade the database to the newest schema (also done at every start)."""
    from sessions.db import current_revision

    with store() as database:
        typer.echo(f"{_safe_url(database)} is at revision {current_revision(database.engine)}")


def _read_password(from_stdin: bool, prompt: str) -> str:
    """A password from standard input, or asked for twice on the terminal."""
    from sessions.errors import StoreConfigError

    if from_stdin:
        return sys.stdin.readline().rstrip("\r\n")
    password = getpass.getpass(prompt)
    if getpass.getpass("again: ") != password:
        raise fail(StoreConfigError("user.password: the two entries differ"))
    return password


def users_add(
    name: Annotated[str, typer.Argument(help="Log-in name: letters, digits or _ . @ -.")],
    role: Annotated[str, typer.Option(help="therapist, researcher or admin.")] = "therapist",
    password_stdin: Annotated[
        bool, typer.Option("--password-stdin", help="Read the password from standard input.")
    ] = False,
    site: SiteOption = None,
) -> None:
    """Add a user to one or more sites (default: the only site there is); the password is
    asked for (twice) or read from standard input."""
    from sessions.repository import add_audit_record, create_user
    from sessions.sites import default_site

    password = _read_password(password_stdin, "password: ")
    with store() as database:
        try:
            with database.transaction() as db:
                sites = [parse_membership(s) for s in site or []] or [
                    (default_site(db, field="--site").name, "member")
                ]
                user = create_user(db, name, role, password, dict(sites))
                user_id = user.id
                details = {"user_id": user_id, "role": role, "sites": dict(sites)}
                add_audit_record(db, cli_actor(), "user_add", f"user {name}", details)
        except ExotutorError as err:
            raise fail(err) from None
    where = ", ".join(s for s, _ in sites)
    ERR_CONSOLE.print(f"user {name!r} ({role}) added with id {user_id} to {where}", highlight=False)


def _update_account(name: str, done: str, action: str, **changes: object) -> None:
    """Change an account (its tokens are revoked) with an audit row of ``action``."""
    from sqlalchemy import select

    from sessions.errors import NotFoundError
    from sessions.models import User
    from sessions.repository import add_audit_record, update_account

    with store() as database:
        try:
            with database.transaction() as db:
                user = db.scalar(select(User).where(User.username == name))
                if user is None:
                    raise NotFoundError(f"user {name!r} does not exist")
                before = (user.role, bool(user.disabled))
                update_account(db, user, **changes)  # type: ignore[arg-type]
                details: dict[str, object] = {"user_id": user.id}
                if "role" in changes:
                    details |= {"from": before[0], "to": user.role}
                if "disabled" in changes:
                    details |= {"was_disabled": before[1], "disabled": bool(user.disabled)}
                add_audit_record(db, cli_actor(), action, f"user {name}", details)
        except ExotutorError as err:
            raise fail(err) from None
    ERR_CONSOLE.print(f"user {name!r} {done}; their tokens are revoked", highlight=False)


UserName = Annotated[str, typer.Argument(help="The user's log-in name.")]


def users_disable(name: UserName) -> None:
    """Disable an account: no more logins; a running server ends its sessions within 1 s."""
    _update_account(name, "disabled", "user_disable", disabled=True)


def users_enable(name: UserName) -> None:
    """Enable a disabled account again (the user logs in anew)."""
    _update_account(name, "enabled", "user_enable", disabled=False)


def users_passwd(
    name: UserName,
    password_stdin: Annotated[
        bool, typer.Option("--password-stdin", help="Read the password from standard input.")
    ] = False,
) -> None:
    """Set a user's password (asked for twice, or read from standard input)."""
    _update_account(
        name,
        "has a new password",
        "user_password",
        password=_read_password(password_stdin, "new password: "),
    )


def users_role(
    name: UserName,
    role: Annotated[str, typer.Option(help="therapist, researcher or admin.")],
) -> None:
    """Change a user's role (their tokens end: the role is part of every token)."""
    _update_account(name, f"is now {role}", "user_role", role=role)


def users_list() -> None:
    """Every user: id, name, role, sites, when added, whether disabled."""
    from rich.table import Table
    from sqlalchemy import select

    from sessions.models import User
    from sessions.sites import memberships

    with store() as database, database.session() as db:
        table = Table("id", "username", "role", "sites", "created", "disabled")
        for user in db.scalars(select(User).order_by(User.id)):
            table.add_row(
                str(user.id),
                user.username,
                user.role,
                ", ".join(
                    s if r == "member" else f"{s} ({r})"
                    for s, r in memberships(db, user.id).items()
                ),
                user.created_at.isoformat(),
                "yes" if user.disabled else "",
            )
    Console().print(table)


def register(app: typer.Typer) -> None:
    """Add `report`, `export`, `replay`, `progress` and the `patients`, `sessions`, `db` and `users` groups."""
    patients_app = typer.Typer(no_args_is_help=True, help="Patients (pseudonymous codes).")
    sessions_app = typer.Typer(no_args_is_help=True, help="Recorded sessions.")
    db_app = typer.Typer(no_args_is_help=True, help="The session store's database.")
    users_app = typer.Typer(no_args_is_help=True, help="People who log in to the server.")
    app.add_typer(users_app, name="users")
    app.add_typer(patients_app, name="patients")
    app.add_typer(sessions_app, name="sessions")
    app.add_typer(db_app, name="db")
    app.command()(report)
    app.command()(export)
    app.command()(replay)
    app.command()(progress)
    patients_app.command("add")(patients_add)
    patients_app.command("list")(patients_list)
    patients_app.command("delete")(patients_delete)
    sessions_app.command("list")(sessions_list)
    sessions_app.command("simulate")(sessions_simulate)
    db_app.command("info")(db_info)
    db_app.command("upgrade")(db_upgrade)
    users_app.command("add")(users_add)
    users_app.command("list")(users_list)
    users_app.command("disable")(users_disable)
    users_app.command("enable")(users_enable)
    users_app.command("passwd")(users_passwd)
    users_app.command("role")(users_role)
    sites_cli.register(app, users_app)
