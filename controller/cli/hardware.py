"""``exotutor can-check`` (commissioning a drive), ``exotutor emulate-drive`` (an emulated
drive on a bus, in its own process) and ``exotutor bench loop`` (loop timing)."""

import contextlib
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Annotated, Any

import typer
from rich.console import Console

from controller.cli._app import ERR_CONSOLE, fail
from controller.errors import ConfigError, ExotutorError

SIMULATE_PLANTS = ("sim", "can-emulator")


@contextlib.contextmanager
def _progress(label: str, total: int, unit: str) -> Iterator[Callable[[int, int], None] | None]:
    """A progress bar on stderr when it is a terminal; yields its update callback (or None)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    if not ERR_CONSOLE.is_terminal:
        yield None
        return
    with Progress(
        TextColumn(label),
        BarColumn(),
        TextColumn(f"{{task.completed}}/{{task.total}} {unit}"),
        TimeRemainingColumn(),
        console=ERR_CONSOLE,
        transient=True,
    ) as bar:
        task = bar.add_task(label, total=total)
        yield lambda done, _total: bar.update(task, completed=done)


def simulate_on_plant(plant: str, setup: Any, controller: Any, steps: int) -> Any:
    """``exotutor simulate --plant``: the session through the real-time loop on ``plant``.

    Same result type (and so the same JSON) as the simulator; a progress bar on a terminal.

    Raises:
        ConfigError: an unknown plant name.
        PlantError: the plant did not come up.
    """
    from controller.sim.through_loop import simulate_through_loop

    if plant not in SIMULATE_PLANTS:
        raise ConfigError(f"--plant {plant!r}: allowed values are {', '.join(SIMULATE_PLANTS)}")
    with _progress(f"simulating on {plant}", steps, "steps") as update:
        return simulate_through_loop(setup, controller, steps, plant, progress=update)


def can_check(
    interface: str,
    channel: str,
    node_id: int,
    bitrate: int = 500_000,
    profile: str = "epos4",
    eds: str | None = None,
    emulate: bool = False,
) -> dict[str, Any]:
    """Bring one drive up to *operation enabled* at zero torque, then back down.

    With ``emulate``, an emulated drive joins the same bus first: in a child process
    (``exotutor emulate-drive``'s), except on ``virtual``, which does not leave its process
    (there it runs in this one). Returns ``{"device_name", "modes", "rated_torque_nm",
    "state_reached", "state_after", "node_id", "profile", "interface", "channel",
    "bitrate"}``.

    Raises:
        ConfigError: bad settings.
        PlantError: the drive did not answer, refused a setting or did not enable.
    """
    from controller.hardware.can_plant import load_object_dictionary
    from controller.hardware.drive import CanDrive
    from controller.hardware.network import CanNetwork
    from controller.hardware.profiles import drive_profile
    from controller.hardware.settings import CanSettings

    settings = CanSettings(
        interface=interface,
        channel=channel,
        bitrate=bitrate,
        profile=profile,
        node_ids={"knee": node_id},
        eds_path=eds,
    )
    emulator = _emulated_drive(settings) if emulate else None
    net: CanNetwork | None = None
    drive: CanDrive | None = None
    try:
        if emulator is not None:
            emulator.start()
        net = CanNetwork.from_settings(settings).connect()
        drive = CanDrive(
            net,
            "knee",
            node_id,
            settings,
            drive_profile(profile),
            load_object_dictionary(settings, node_id),
            60.0,
            threading.Condition(),
        )
        info = drive.bring_up()
        reached = drive.statusword().value
        problems = drive.shutdown()
        after = drive.statusword().value
        if problems:
            raise ExotutorError("; ".join(problems))
    finally:
        if drive is not None:
            drive.detach()
        if net is not None:
            net.close()
        if emulator is not None:
            emulator.close()
    return {
        "device_name": info.device_name,
        "modes": list(info.modes),
        "rated_torque_nm": info.rated_torque_nm,
        "state_reached": reached,
        "state_after": after,
        "node_id": node_id,
        "profile": profile,
        "interface": interface,
        "channel": channel,
        "bitrate": bitrate,
    }


class _InProcessEmulator:
    """The emulated drive in this process (``virtual`` only: its bus stays in-process)."""

    def __init__(self, settings: Any) -> None:
        from controller.hardware.emulator import DriveEmulator

        self._emulator = DriveEmulator(_knee_setup(), settings)

    def start(self) -> None:
        self._emulator.start()

    def close(self) -> None:
        self._emulator.close()


class _ChildEmulator:
    """The emulated drive in a child process, as ``exotutor emulate-drive`` runs it."""

    def __init__(self, settings: Any) -> None:
        from controller.hardware.emulator_process import EmulatorProcess, EmulatorSpec

        self._process = EmulatorProcess(EmulatorSpec(_knee_setup(), settings))

    def start(self) -> None:
        self._process.wait_ready()

    def close(self) -> None:
        self._process.close()


def _knee_setup() -> Any:
    from controller.model.exoskeleton import Exoskeleton
    from controller.system.setup import SimulationSetup

    return SimulationSetup(exoskeleton=Exoskeleton.named("knee"))


def _emulated_drive(settings: Any) -> _InProcessEmulator | _ChildEmulator:
    if settings.interface == "virtual":
        return _InProcessEmulator(settings)
    return _ChildEmulator(settings)


def emulate_drive(
    interface: str,
    channel: str,
    node_id: int,
    bitrate: int = 500_000,
    profile: str = "epos4",
    eds: str | None = None,
    faults: tuple[str, ...] = (),
    duration_s: float = 0.0,
    on_ready: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """One emulated drive (a knee on a simulated leg) on a bus, until SIGINT/SIGTERM or
    ``duration_s`` (0: no limit); returns ``{"syncs", ...}``.

    Raises:
        ConfigError: bad settings or a bad fault.
        PlantError: the bus did not open.
    """
    import signal

    from controller.hardware.emulator_process import EmulatorSpec, parse_fault, serve
    from controller.hardware.settings import CanSettings

    for fault in faults:
        parse_fault(fault)
    settings = CanSettings(
        interface=interface,
        channel=channel,
        bitrate=bitrate,
        profile=profile,
        node_ids={"knee": node_id},
        eds_path=eds,
    )
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }

    def wait() -> None:
        limit = duration_s if duration_s > 0.0 else math.inf
        started = time.monotonic()
        while not stop.wait(0.2) and time.monotonic() - started < limit:
            pass

    try:
        report = serve(EmulatorSpec(_knee_setup(), settings, faults=faults), wait, on_ready)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return {"syncs": report["syncs"], "node_id": node_id, "interface": interface}


def emulate_drive_command(
    interface: Annotated[
        str, typer.Option(help="python-can interface: exotutor-unix, socketcan (vcan) ...")
    ] = "exotutor-unix",
    channel: Annotated[str, typer.Option(help="python-can channel, e.g. vcan0.")] = "exotutor",
    node_id: Annotated[int, typer.Option("--node-id", help="CANopen node id of the drive.")] = 1,
    profile: Annotated[str, typer.Option(help="Drive profile: epos4 or epos2.")] = "epos4",
    fault: Annotated[
        list[str] | None,
        typer.Option(
            "--fault",
            help="Inject a fault, KIND:VALUE@SECONDS (value and delay optional; repeatable): "
            "drop-tpdos:N, delay-tpdos:S, no-heartbeat, fault:CODE, persistent-fault:CODE, "
            "emcy:CODE, bus-off.",
        ),
    ] = None,
    bitrate: Annotated[int, typer.Option(help="Bit rate: 500000 or 1000000.")] = 500_000,
    eds: Annotated[
        str | None, typer.Option(help="An EDS/DCF to emulate (default: the project's minimal one).")
    ] = None,
    duration: Annotated[
        float, typer.Option(help="Exit after this long, s (0: until Ctrl-C / SIGTERM).")
    ] = 0.0,
) -> None:
    """Emulate one EPOS4 (or EPOS2) drive on a simulated knee, on a CAN bus, until stopped."""

    def ready(info: dict[str, Any]) -> None:
        typer.echo(
            f"emulated {profile} node {node_id} on {interface}:{channel} ready (pid {info['pid']})"
        )
        sys.stdout.flush()

    try:
        report = emulate_drive(
            interface,
            channel,
            node_id,
            bitrate,
            profile,
            eds,
            tuple(fault or ()),
            duration,
            on_ready=ready,
        )
    except ExotutorError as err:
        raise fail(err) from None
    typer.echo(f"stopped after {report['syncs']} SYNCs")


def can_check_command(
    interface: Annotated[
        str, typer.Option(help="python-can interface: socketcan, pcan, kvaser, virtual ...")
    ] = "virtual",
    channel: Annotated[str, typer.Option(help="python-can channel, e.g. can0.")] = "exotutor",
    node_id: Annotated[int, typer.Option("--node-id", help="CANopen node id of the drive.")] = 1,
    bitrate: Annotated[int, typer.Option(help="Bit rate: 500000 or 1000000.")] = 500_000,
    profile: Annotated[str, typer.Option(help="Drive profile: epos4 or epos2.")] = "epos4",
    eds: Annotated[
        str | None, typer.Option(help="The drive's EDS/DCF (default: the project's minimal one).")
    ] = None,
    emulate: Annotated[
        bool, typer.Option("--emulate", help="Put an emulated EPOS4 on the same bus first.")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Commission a drive: bring it to operation enabled at zero torque and back down."""
    from rich.table import Table

    try:
        found = can_check(interface, channel, node_id, bitrate, profile, eds, emulate)
    except ExotutorError as err:
        raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(found, indent=2))
        return
    table = Table(title=f"node {node_id} on {interface}:{channel} at {bitrate} bit/s")
    table.add_column("")
    table.add_column("found")
    table.add_row("device name", found["device_name"])
    table.add_row("modes", ", ".join(found["modes"]))
    table.add_row("rated torque", f"{found['rated_torque_nm']:.4f} N m (motor)")
    table.add_row("state reached", found["state_reached"])
    table.add_row("state after", found["state_after"])
    Console().print(table)


def bench_loop_command(
    rate: Annotated[float, typer.Option(help="Loop rate, Hz (50-2000).")] = 200.0,
    duration: Annotated[float, typer.Option(help="Run length, s.")] = 30.0,
    plant: Annotated[str, typer.Option(help="Plant: can-emulator or sim.")] = "can-emulator",
    stream: Annotated[
        bool,
        typer.Option("--stream", help="A second process streams the telemetry meanwhile."),
    ] = False,
    spin_us: Annotated[
        float, typer.Option(help="Spin this long before each deadline, µs (0: sleep only).")
    ] = 300.0,
    realtime_priority: Annotated[
        int,
        typer.Option(
            help="Run the loop under SCHED_FIFO at this priority (1-99, Linux; where the "
            "system refuses it, the normal scheduler); 0: the normal scheduler. Default: the "
            "server's loop_realtime_priority, so the figure is the loop as a session runs it."
        ),
    ] = 50,
    floor: Annotated[
        bool,
        typer.Option(
            "--floor/--no-floor",
            help="Also run a do-nothing loop with the same pacer, priority and CPU (half the "
            "ticks before the session, half after): the machine's floor.",
        ),
    ] = True,
    changes: Annotated[
        int,
        typer.Option(
            help="Make this many live changes of each kind (weights, a controller parameter, "
            "an estimator change, a controller replacement there and back) and count the "
            "misses near them (from sending to 100 ms after taking effect)."
        ),
    ] = 0,
    controller: Annotated[
        str | None,
        typer.Option(help="Controller kind (default fixed; mpc with --changes)."),
    ] = None,
    pin: Annotated[
        bool,
        typer.Option(
            "--pin/--no-pin",
            help="Pin the loop and the floor to the last CPU and the emulator to the others "
            "(where there are several). Default: not pinned, as a session runs.",
        ),
    ] = False,
    lock: Annotated[
        bool,
        typer.Option("--lock/--no-lock", help="Lock the loop process's memory (mlockall)."),
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Time the real-time loop in its own process: lateness p50/p99 and deadline misses,
    beside the machine's floor."""
    from rich.table import Table

    from controller.bench.loop import benchmark_loop

    try:
        with _progress(f"loop at {rate:g} Hz", round(rate * duration), "ticks") as update:
            result = benchmark_loop(
                rate,
                duration,
                plant,
                stream=stream,
                spin_s=spin_us * 1e-6,
                realtime_priority=realtime_priority or None,
                progress=update,
                floor=floor,
                changes=changes,
                controller=controller,
                pin=pin,
                lock=lock,
            )
    except ExotutorError as err:
        raise fail(err) from None
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    table = Table(
        title=f"real-time loop, {plant}, {duration:g} s" + (", streaming" if stream else "")
    )
    for col in ("", "rate (Hz)", "ticks", "lateness p50 (µs)", "p99 (µs)", "max (µs)", "misses"):
        table.add_column(col, justify="right")
    table.add_row(
        "loop",
        f"{result['rate_hz']:g}",
        str(result["ticks"]),
        f"{result['lateness_p50_us']:.0f}",
        f"{result['lateness_p99_us']:.0f}",
        f"{result['lateness_max_us']:.0f}",
        str(result["misses"]),
    )
    if "floor_misses" in result:
        table.add_row(
            "floor",
            f"{result['rate_hz']:g}",
            str(result["floor_ticks"]),
            f"{result['floor_p50_us']:.0f}",
            f"{result['floor_p99_us']:.0f}",
            f"{result['floor_max_us']:.0f}",
            str(result["floor_misses"]),
        )
    Console().print(table)
    if "misses_near_changes" in result:
        typer.echo(
            f"live changes {result['changes']}: {result['misses_near_changes']} misses near "
            f"them (the floor predicts {result['floor_expected_near_changes']:.2f})"
        )
    typer.echo(f"safety state at the end: {result['safety_state']}")


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    """Add `can-check`, `emulate-drive`, `loop`."""
    app.command("can-check")(can_check_command)
    app.command("emulate-drive")(emulate_drive_command)
    bench_app.command("loop")(bench_loop_command)
