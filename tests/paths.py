"""Where the tests find the repository's files and the shared data beside the repository."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
HOLDOUT = REPO.parent / "shared" / "data" / "holdout"
"""Real trials nothing was tuned to (checked once, never used to choose between designs)."""
