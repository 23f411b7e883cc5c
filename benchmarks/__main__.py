"""Run every benchmark and print one table (``--json`` for machine-readable output)."""

from __future__ import annotations

import argparse
import json

from benchmarks.bench_dynamics import bench_forward_dynamics
from benchmarks.bench_estimation import bench_estimation
from benchmarks.bench_estop import bench_estop
from benchmarks.bench_loop import bench_loop
from benchmarks.bench_simulation import bench_simulation
from benchmarks.bench_tick import bench_ticks
from benchmarks.bench_websocket import bench_websocket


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
    parser.add_argument(
        "--estop-presses", type=int, default=40, help="e-stop presses per condition"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    results = {
        "forward_dynamics": bench_forward_dynamics(),
        "simulation": bench_simulation(args.steps),
        "estimation": bench_estimation(),
        "mpc_tick": bench_ticks(),
        "realtime_loop": bench_loop(args.loop_duration),
        "websocket_fan_out": bench_websocket(args.ws_duration, args.ws_clients),
        "estop": bench_estop(args.estop_presses),
    }
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for name, rows in results.items():
        print(f"\n== {name}")
        for key, value in rows.items():
            print(
                f"  {key:<40} {value:>12.4g}"
                if isinstance(value, float)
                else f"  {key:<40} {value!s:>12}"
            )


if __name__ == "__main__":
    main()
