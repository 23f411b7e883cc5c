"""The MPC tick budget (see controller/bench/tick.py): knee only and all three joints."""

from __future__ import annotations

from controller.bench.tick import bench_tick


def bench_ticks(steps: int = 20) -> dict[str, float]:
    knee = bench_tick(steps, "knee")
    full = bench_tick(steps, "full")
    return {
        **{f"knee_{k}": v for k, v in knee.items()},
        **{f"full_{k}": v for k, v in full.items()},
    }
