"""Never worse than no robot: E_RMS of ``mpc`` and ``optimal`` at the product's defaults against
``transparent``, per preset and participation over seeds 1-5 (``make never-worse``; about 2 min
on 2 cores). Prints the Markdown table; ``--json FILE`` also writes every trial; exit 1 when a
controller's mean E_RMS is above the transparent run's anywhere, or not below it for
moderate and severe.

    python -m benchmarks.never_worse [--seeds 1 2 3 4 5] [--steps 30] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from controller.sim.baseline import compare_with_transparent, never_worse_table, summary_rows


def failures(rows: list[dict]) -> list[str]:
    """The rows that break the rule: worse than transparent on average, or (moderate, severe)
    not better."""
    out = []
    for r in rows:
        strict = r["preset"] in ("moderate", "severe")
        if r["difference_deg"] > 0.0 or (strict and not r["difference_deg"] < 0.0):
            out.append(
                f"{r['controller']} {r['preset']} {r['participation']}: "
                f"{r['difference_deg']:+.3f} deg against transparent"
            )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.never_worse", description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    results = compare_with_transparent(seeds=args.seeds, steps=args.steps)
    rows = summary_rows(results)
    print(never_worse_table(results))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)
    bad = failures(rows)
    for line in bad:
        print("FAIL", line, file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
