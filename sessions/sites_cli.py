"""The sites' commands and a user's memberships, on the ``exotutor`` application:

* ``exotutor sites add NAME``, ``exotutor sites list [--json]``
* ``exotutor users sites NAME [--add SITE[:ROLE]]… [--remove SITE]…`` (no option: list them)

Every change is audited as the API's are (``site_add``, ``user_sites``), the actor being the
operating-system user who ran the command. Registered by :func:`sessions.cli.register`.
"""

import getpass
import json
from typing import Annotated

import typer

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ExotutorError

SiteOption = Annotated[
    list[str] | None,
    typer.Option(
        "--site",
        help="A site the user is a member of (repeatable; default: the only site there is).",
    ),
]


def cli_actor() -> str:
    """Who a command's audit rows name: the operating-system user, marked as the CLI's."""
    return f"{getpass.getuser()} (cli)"


def parse_membership(text: str) -> tuple[str, str]:
    """``SITE`` or ``SITE:ROLE`` (role member, therapist or admin) as (site, role)."""
    site, _, role = text.partition(":")
    return site, role or "member"


def sites_add(name: Annotated[str, typer.Argument(help="The site's name, e.g. ward-b.")]) -> None:
    """Add a site (a clinic, ward or lab): patients belong to one, users are members."""
    from sessions.cli import store
    from sessions.repository import add_audit_record
    from sessions.sites import create_site

    with store() as database:
        try:
            with database.transaction() as db:
                site = create_site(db, name)
                add_audit_record(db, cli_actor(), "site_add", f"site {name}", {"site_id": site.id})
                site_id = site.id
        except ExotutorError as err:
            raise fail(err) from None
    ERR_CONSOLE.print(f"site {name!r} added with id {site_id}", highlight=False)


def sites_list(
    as_json: Annotated[bool, typer.Option("--json", help="JSON instead of a table.")] = False,
) -> None:
    """Every site with its numbers of members and patients."""
    from rich.console import Console
    from rich.table import Table
    from sqlalchemy import func, select

    from sessions.cli import store
    from sessions.models import Patient, SiteMember
    from sessions.sites import list_sites

    with store() as database, database.session() as db:
        rows = [
            {
                "id": s.id,
                "name": s.name,
                "created_at": s.created_at.isoformat(),
                "members": db.scalar(select(func.count()).where(SiteMember.site_id == s.id)),
                "patients": db.scalar(select(func.count()).where(Patient.site_id == s.id)),
            }
            for s in list_sites(db)
        ]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table("id", "name", "members", "patients", "created")
    for r in rows:
        table.add_row(*(str(r[k]) for k in ("id", "name", "members", "patients", "created_at")))
    Console().print(table)


def users_sites(
    name: Annotated[str, typer.Argument(help="The user's log-in name.")],
    add: Annotated[
        list[str] | None,
        typer.Option(
            "--add",
            help="Make the user a member of SITE (repeatable); SITE:therapist lets a "
            "researcher read notes there, SITE:admin makes them the site's admin.",
        ),
    ] = None,
    remove: Annotated[
        list[str] | None, typer.Option("--remove", help="End the membership of SITE (repeatable).")
    ] = None,
) -> None:
    """Show a user's sites, or change them (--add, --remove); changes are audited."""
    from sessions.cli import store
    from sessions.repository import add_audit_record, get_user
    from sessions.sites import memberships, set_memberships

    with store() as database:
        try:
            with database.transaction() as db:
                user = get_user(db, name)
                before = memberships(db, user.id)
                after = dict(before)
                for site in remove or []:
                    after.pop(site, None)
                for entry in add or []:
                    site, role = parse_membership(entry)
                    after[site] = role
                if after != before:
                    set_memberships(db, user, after)
                    details = {"user_id": user.id, "from": before, "to": after}
                    add_audit_record(db, cli_actor(), "user_sites", f"user {name}", details)
        except ExotutorError as err:
            raise fail(err) from None
    listed = ", ".join(f"{s} ({r})" for s, r in after.items()) or "none"
    ERR_CONSOLE.print(f"user {name!r}: sites {listed}", highlight=False)


def register(app: typer.Typer, users_app: typer.Typer) -> None:
    """Add the ``sites`` group and ``users sites``."""
    sites_app = typer.Typer(no_args_is_help=True, help="Sites: who may see which patients.")
    app.add_typer(sites_app, name="sites")
    sites_app.command("add")(sites_add)
    sites_app.command("list")(sites_list)
    users_app.command("sites")(users_sites)
