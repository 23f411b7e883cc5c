"""The devices' commands, on the ``exotutor`` application:

* ``exotutor devices add NAME --site SITE --plant sim|can|can-emulator [--interface I]
  [--channel C] [--node-id JOINT=N]… [--limit KEY=VALUE]… [--owner-host HOST]``
* ``exotutor devices list [--json]``
* ``exotutor devices check NAME``: the commissioning dry run of ``can-check`` for each of the
  device's drives (a ``sim`` device has nothing to check)

A device's limits are validated by the server's own settings rules
(:func:`backend.devices.settings_with`); an addition is audited (``device_add``), the actor
being the operating-system user who ran the command, as for sites
(:func:`sessions.sites_cli.cli_actor`).
"""

import json
from typing import Annotated, Any

import typer

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ExotutorError


def devices_add(
    name: Annotated[str, typer.Argument(help="The device's name, e.g. exo-ward-b.")],
    site: Annotated[str, typer.Option("--site", help="The site the device belongs to.")],
    plant: Annotated[
        str, typer.Option("--plant", help="What drives it: sim, can or can-emulator.")
    ],
    interface: Annotated[
        str | None, typer.Option(help="python-can interface (default EXOTUTOR_CAN_INTERFACE).")
    ] = None,
    channel: Annotated[
        str | None, typer.Option(help="python-can channel (default EXOTUTOR_CAN_CHANNEL).")
    ] = None,
    node_id: Annotated[
        list[str] | None,
        typer.Option("--node-id", help="JOINT=N: the drive's CANopen node id (repeatable)."),
    ] = None,
    limit: Annotated[
        list[str] | None,
        typer.Option(
            "--limit",
            help="KEY=VALUE: an installation limit of this device, named as the server "
            "setting (e.g. velocity_limit_rad_s=8, torque_limit_nm.knee=40; repeatable); "
            "a key not given: the server's.",
        ),
    ] = None,
    owner_host: Annotated[
        str | None, typer.Option(help="The server the device is wired to (default: any).")
    ] = None,
) -> None:
    """Add a device (an exoskeleton, or a simulated one) to a site."""
    from backend.devices import parse_limits, parse_node_ids, settings_with
    from backend.settings import Settings
    from sessions.cli import store
    from sessions.devices import create_device
    from sessions.repository import add_audit_record
    from sessions.sites import get_site
    from sessions.sites_cli import cli_actor

    try:
        limits = parse_limits(limit or [])
        node_ids = parse_node_ids(node_id or [])
        settings_with(Settings(), {"plant": plant, **limits})  # the settings' own rules
    except ExotutorError as err:
        raise fail(err) from None
    with store() as database:
        try:
            with database.transaction() as db:
                device = create_device(
                    db,
                    name,
                    get_site(db, site),
                    plant,
                    interface=interface,
                    channel=channel,
                    node_ids=node_ids,
                    limits=limits,
                    owner_host=owner_host,
                )
                details: dict[str, Any] = {
                    "device_id": device.id,
                    "site": site,
                    "plant": plant,
                    "interface": interface,
                    "channel": channel,
                    "node_ids": node_ids,
                    "limits": limits,
                }
                add_audit_record(db, cli_actor(), "device_add", f"device {name}", details)
                device_id = device.id
        except ExotutorError as err:
            raise fail(err) from None
    ERR_CONSOLE.print(f"device {name!r} added with id {device_id}", highlight=False)


def devices_list(
    as_json: Annotated[bool, typer.Option("--json", help="JSON instead of a table.")] = False,
) -> None:
    """Every device with its site, plant and wiring."""
    from rich.console import Console
    from rich.table import Table

    from backend.devices import device_row
    from sessions.cli import store
    from sessions.devices import list_devices

    with store() as database, database.session() as db:
        rows = [device_row(d) for d in list_devices(db)]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table("id", "name", "site", "plant", "bus", "node ids", "limits")
    for r in rows:
        bus = f"{r['interface'] or '-'}:{r['channel'] or '-'}"
        nodes = ", ".join(f"{j}={n}" for j, n in r["node_ids"].items()) or "-"
        table.add_row(
            str(r["id"]), r["name"], r["site"], r["plant"], bus, nodes, str(len(r["limits"]))
        )
    Console().print(table)


def devices_check(
    name: Annotated[str, typer.Argument(help="The device's name.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Commission a device's drives: each to operation enabled at zero torque and back down
    (the dry run of ``can-check``, with the device's bus and node ids)."""
    from backend.devices import device_settings
    from backend.settings import Settings
    from controller.cli.hardware import can_check
    from sessions.cli import store
    from sessions.devices import get_device

    with store() as database, database.session() as db:
        try:
            device = get_device(db, name)
            settings = device_settings(Settings(), device)
        except ExotutorError as err:
            raise fail(err) from None
        plant = device.plant
    if plant == "sim":
        ERR_CONSOLE.print(
            f"device {name!r} is simulated (plant sim): there is no drive to check",
            highlight=False,
        )
        return
    found: dict[str, Any] = {}
    for joint, node in (settings.can_node_ids or {"knee": 1}).items():
        try:
            found[joint] = can_check(
                settings.can_interface,
                settings.can_channel,
                node,
                settings.can_bitrate,
                emulate=plant == "can-emulator",
            )
        except ExotutorError as err:
            raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(found, indent=2))
        return
    for joint, answer in found.items():
        ERR_CONSOLE.print(
            f"{joint}: node {answer['node_id']} {answer['device_name']} on "
            f"{answer['interface']}:{answer['channel']}: reached {answer['state_reached']}, "
            f"left {answer['state_after']}",
            highlight=False,
        )


def register(app: typer.Typer) -> None:
    """Add the ``devices`` group."""
    devices_app = typer.Typer(no_args_is_help=True, help="Devices: the site's exoskeletons.")
    app.add_typer(devices_app, name="devices")
    devices_app.command("add")(devices_add)
    devices_app.command("list")(devices_list)
    devices_app.command("check")(devices_check)
