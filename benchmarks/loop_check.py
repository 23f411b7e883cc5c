"""The loop's acceptance runs against the machine's floor, as one table (``make loop-check``).

Runs exactly these commands (each also measures the floor: a do-nothing loop with the same
pacer, priority and CPU, half before and half after the session):

* 10 x ``exotutor bench loop --duration 20 --json`` (200 Hz, can-emulator): each run's misses
  at most 2 x the floor's + 0.1 % of its ticks, and it ends ``ok``;
* 5 x ``exotutor bench loop --rate 1000 --duration 20 --json``: at most 2 x the floor's +
  0.5 %, and ``ok``;
* 1 x ``exotutor bench loop --duration 30 --changes 20 --json`` (20 live changes of each
  kind on an MPC session at 200 Hz): no more misses near the changes than the floor's rate
  predicts + 1, and ``ok``.

``python -m benchmarks.loop_check [--runs-200 N] [--runs-1k N] [--duration S]`` for fewer or
shorter runs. The exit status is 1 when any run fails its bound. Take it on a quiet machine:
the load average is printed with each row.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))


def run(args: list[str]) -> dict[str, Any]:
    """One ``exotutor bench loop`` run's JSON (its command line under ``"command"``)."""
    command = [EXE, "bench", "loop", *args, "--json"]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        return {"command": " ".join(command[1:]), "error": proc.stderr.strip()[-300:]}
    out: dict[str, Any] = json.loads(proc.stdout)
    out["command"] = " ".join(["exotutor", *command[1:]])
    out["load_1min"] = os.getloadavg()[0]
    out["why"] = [line for line in proc.stderr.splitlines() if line.startswith("safety:")]
    return out


def judge(out: dict[str, Any], share: float, changes: bool = False) -> tuple[str, str]:
    """``(bound, verdict)`` of one run."""
    if "error" in out:
        return "-", "FAIL (error)"
    if changes:
        expected = out["floor_expected_near_changes"] + 1.0
        ok = out["misses_near_changes"] <= expected and out["safety_state"] == "ok"
        return f"near changes <= {expected:.2f}", "ok" if ok else "FAIL"
    bound = 2 * out["floor_misses"] + share * out["ticks"]
    ok = out["misses"] <= bound and out["safety_state"] == "ok"
    return f"<= {bound:.1f}", "ok" if ok else "FAIL"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs-200", type=int, default=10)
    parser.add_argument("--runs-1k", type=int, default=5)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--changes", type=int, default=20)
    a = parser.parse_args(argv)
    d = f"{a.duration:g}"
    plan: list[tuple[str, list[str], float, bool]] = []
    plan += [("200 Hz", ["--duration", d], 0.001, False)] * a.runs_200
    plan += [("1 kHz", ["--rate", "1000", "--duration", d], 0.005, False)] * a.runs_1k
    if a.changes:
        longer = f"{max(a.duration, 30.0):g}"
        plan.append(
            ("200 Hz + changes", ["--duration", longer, "--changes", str(a.changes)], 0.0, True)
        )
    header = (
        f"{'run':<17}{'load':>6}{'ticks':>7}{'misses':>8}{'floor':>7}{'p99 us':>8}"
        f"{'floor p99':>10}{'skipped':>8}  {'state':<8}{'near chg':>9}  {'bound':<22}verdict"
    )
    print(header)
    failed = 0
    for name, args, share, changes in plan:
        out = run(args)
        bound, verdict = judge(out, share, changes)
        failed += verdict != "ok"
        if "error" in out:
            print(f"{name:<17} {out['command']}: {out['error']}")
            continue
        near = (
            f"{out['misses_near_changes']}/{out['floor_expected_near_changes']:.2f}"
            if changes
            else "-"
        )
        print(
            f"{name:<17}{out['load_1min']:>6.2f}{out['ticks']:>7}{out['misses']:>8}"
            f"{out['floor_misses']:>7}{out['lateness_p99_us']:>8.0f}{out['floor_p99_us']:>10.0f}"
            f"{out['skipped']:>8}  {out['safety_state']:<8}{near:>9}  {bound:<22}{verdict}",
            flush=True,
        )
        for line in out["why"][:3]:  # what stopped it, as the loop logged it
            print(f"{'':<17}{line}")
    print(f"{len(plan) - failed} of {len(plan)} runs within their bounds")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
