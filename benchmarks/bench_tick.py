"""The MPC tick budget (see controller/tick_bench.py): knee only and all three joints."""

from __future__ import annotations

from controller.tick_bench import bench_tick


def bench_ticks(steps: int = 20) -> dict[str, float]:
    knee = bench_tick(steps, "knee")
    full = bench_tick(steps, "full")
    return {
        **{f"knee_{k}": v for k, v in knee.items()},
        **{f"full_{k}": v for k, v in full.items()},
    }
