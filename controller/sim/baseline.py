"""Never worse than no robot: the adaptive controllers' tracking against ``transparent``.

A trial is ``exotutor simulate --controller C --preset P --participation A --seed S --steps N
--json`` at the product's defaults (the same scenario path, so the same numbers); its E_RMS is
the ``metrics`` one (the actuated joints, the last steps). :func:`compare_with_transparent`
runs every (controller, preset, participation, seed) and :func:`never_worse_table` gives, per
controller, preset and participation, the mean ± spread over the seeds and the difference to
the transparent run of the same patient (seed by seed, then averaged). The spread is half the
range over the seeds (max - min) / 2: with five seeds, what one seed may move the mean by.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

PRESETS = ("mild", "moderate", "severe")
PARTICIPATION = ("active", "passive")
ADAPTIVE = ("mpc", "optimal")
BASELINE = "transparent"


@dataclass(frozen=True, slots=True)
class Trial:
    """One simulated session of the comparison."""

    controller: str
    preset: str
    participation: str
    seed: int


def run_trial(
    trial: Trial, steps: int = 30, params: Mapping[str, Any] | None = None
) -> dict[str, float]:
    """E_RMS (deg) and robot torque RMS (N m) of one trial, through the CLI's scenario path;
    ``params``: controller settings other than the defaults (``{"damping_on": "velocity"}``)."""
    from controller.sim.scenario import load_scenario
    from controller.sim.simulator import Simulator
    from controller.sim.summary import summarize

    sc = load_scenario(
        None,
        {
            "preset": trial.preset,
            "controller": {"kind": trial.controller, **dict(params or {})},
            "patient": {"participation": trial.participation},
            "steps": steps,
            "seed": trial.seed,
        },
    )
    result = Simulator(sc.setup, sc.make_controller()).run(sc.steps)
    metrics = summarize(result, trial.preset)["metrics"]
    return {"e_rms_deg": metrics["e_rms_deg"], "tau_robot_rms_nm": metrics["tau_robot_rms_nm"]}


Results = dict[Trial, dict[str, float]]


def compare_with_transparent(
    controllers: Sequence[str] = ADAPTIVE,
    presets: Sequence[str] = PRESETS,
    participations: Sequence[str] = PARTICIPATION,
    seeds: Sequence[int] = (1, 2, 3, 4, 5),
    steps: int = 30,
    progress: Callable[[Trial], None] | None = None,
) -> Results:
    """Every trial of the comparison, the transparent ones included."""
    out: Results = {}
    for kind in (BASELINE, *controllers):
        for preset in presets:
            for participation in participations:
                for seed in seeds:
                    trial = Trial(kind, preset, participation, seed)
                    if progress is not None:
                        progress(trial)
                    out[trial] = run_trial(trial, steps)
    return out


def summary_rows(results: Results) -> list[dict[str, Any]]:
    """Per (controller, preset, participation): E_RMS mean and spread over the seeds, the
    transparent run's, and the mean paired difference (negative: better than no robot)."""
    groups: dict[tuple[str, str, str], dict[int, dict[str, float]]] = {}
    for t, m in results.items():
        groups.setdefault((t.controller, t.preset, t.participation), {})[t.seed] = m
    rows = []
    for (kind, preset, participation), by_seed in groups.items():
        if kind == BASELINE:
            continue
        base = groups[(BASELINE, preset, participation)]
        seeds = sorted(set(by_seed) & set(base))
        e = np.array([by_seed[s]["e_rms_deg"] for s in seeds])
        e0 = np.array([base[s]["e_rms_deg"] for s in seeds])
        tau = np.array([by_seed[s]["tau_robot_rms_nm"] for s in seeds])
        rows.append(
            {
                "controller": kind,
                "preset": preset,
                "participation": participation,
                "seeds": seeds,
                "e_rms_deg": float(e.mean()),
                "e_rms_spread_deg": float(np.ptp(e) / 2.0),
                "transparent_e_rms_deg": float(e0.mean()),
                "transparent_spread_deg": float(np.ptp(e0) / 2.0),
                "difference_deg": float((e - e0).mean()),
                "worst_difference_deg": float((e - e0).max()),
                "tau_robot_rms_nm": float(tau.mean()),
            }
        )
    return rows


def never_worse_table(results: Results) -> str:
    """The Markdown table of :func:`summary_rows`."""
    lines = [
        "| controller | preset | participation | E_RMS (deg) | transparent E_RMS (deg) "
        "| difference, mean (worst seed) | robot torque RMS (N·m) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in summary_rows(results):
        lines.append(
            f"| {r['controller']} | {r['preset']} | {r['participation']} "
            f"| {r['e_rms_deg']:.2f} ± {r['e_rms_spread_deg']:.2f} "
            f"| {r['transparent_e_rms_deg']:.2f} ± {r['transparent_spread_deg']:.2f} "
            f"| {r['difference_deg']:+.2f} ({r['worst_difference_deg']:+.2f}) "
            f"| {r['tau_robot_rms_nm']:.2f} |"
        )
    return "\n".join(lines)
