"""Run every benchmark and print one table (``--json`` for machine-readable output).

The last table, ``under_load``, is the real-time loop on the CAN emulator idle and while a
server streams to 10 sockets, renders a report and takes a login flood (bench_load.py).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

from benchmarks.bench_dynamics import bench_forward_dynamics
from benchmarks.bench_estimation import bench_estimation
from benchmarks.bench_estop import bench_estop
from benchmarks.bench_load import bench_load
from benchmarks.bench_load import print_table as print_load_table
from benchmarks.bench_loop import bench_loop
from benchmarks.bench_simulation import bench_simulation
from benchmarks.bench_tick import bench_ticks
from benchmarks.bench_websocket import bench_websocket

BENCHMARKS: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "forward_dynamics": lambda a: bench_forward_dynamics(),
    "simulation": lambda a: bench_simulation(a.steps),
    "estimation": lambda a: bench_estimation(),
    "mpc_tick": lambda a: bench_ticks(),
    "realtime_loop": lambda a: bench_loop(a.loop_duration),
    "websocket_fan_out": lambda a: bench_websocket(a.ws_duration, a.ws_clients),
    "estop": lambda a: bench_estop(a.estop_presses),
    "under_load": lambda a: bench_load(a.load_duration, a.ws_clients),
}


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--steps", type=int, default=60, help="steps of the simulation benchmark")
    parser.add_argument(
        "--loop-duration",
        type=float,
        default=1.5,
        help="seconds per real-time loop run (the issue's 60 s: exotutor bench loop)",
    )
    parser.add_argument(
        "--ws-duration", type=float, default=5.0, help="seconds per WebSocket fan-out window"
    )
    parser.add_argument("--ws-clients", type=int, default=10, help="WebSocket clients at 50 Hz")
    parser.add_argument("--estop-presses", type=int, default=200, help="e-stop presses per load")
    parser.add_argument(
        "--load-duration",
        type=float,
        default=20.0,
        help="seconds of the loop per condition of the under-load table",
    )
    parser.add_argument(
        "--only", action="append", choices=sorted(BENCHMARKS), help="run only these (repeatable)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    results = {
        name: BENCHMARKS[name](args) for name in BENCHMARKS if name in (args.only or BENCHMARKS)
    }
    if args.json:
        print(json.dumps(results, indent=2))
        return
    load = results.pop("under_load", None)
    for name, rows in results.items():
        print(f"\n== {name}")
        for key, value in rows.items():
            print(
                f"  {key:<40} {value:>12.4g}"
                if isinstance(value, float)
                else f"  {key:<40} {value!s:>12}"
            )
    if load is not None:
        print("\n== under_load")
        print_load_table(load)


if __name__ == "__main__":
    main()
