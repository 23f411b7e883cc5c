"""Assist-as-needed properties of the adaptive controllers (the stiffness MPC and the per-step
optimum, each at its defaults) over a grid of patients and settings.

Seed 002 Table 10 shows the shape at one setting (1.9 km/h, damping 0, a healthy subject):
more stiffness for a passive patient, tracking between fixed K = 80 and K = 20. The product
runs elsewhere (the dashboard's damping is 2 N m s/rad, patients walk at 1.5-3.5 km/h), so the
shape is checked where it runs. Each grid point is a patient (preset, participation, seed),
a speed, a robot damping and an exoskeleton; at each, six trials: each adaptive controller
at its defaults and with ``beta`` four times larger, and fixed K = 80 and K = 20 with the same
damping and damping law. Properties, for each adaptive controller:

* **P1** the passive patient gets more mean stiffness than the active one;
* **P2** its E_RMS lies between fixed K = 80's and K = 20's (within
  :data:`E_RMS_TOLERANCE_DEG`, see there);
* **P3** more impairment never gets less assistance: severe >= moderate >= mild in mean
  stiffness and in the robot's assistive (spring) torque, for active patients (a passive
  patient is relaxed at the actuated joints whatever the preset: seed 002 §7, so the presets
  do not differ there);
* **P4** a larger ``beta / alpha`` never raises the mean stiffness.

A failure may be *explained*: the point's own fixed trials show the patient given less
needs less help, already tracks as well as under K = 80 (P1), or gains less from stiffness,
or (P3) the two numbers tie within the controller's step-to-step spread or within the
point's seed-to-seed spread over the seeds that ran (:mod:`controller.sim.property_explanations`, each criterion checked, none a list of
places). The suite's sample and ``make grid`` pass
only when every failure is explained.

Means are over the actuated joints and the ticks of the last :data:`LAST_STEPS` steps. The
trials run in worker processes (at most :data:`MAX_WORKERS`); each is a pure function of its
point, so results do not depend on the order they finish in.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from controller.errors import ConfigError
from controller.sim import property_explanations as why

MAX_WORKERS = 2
STEPS = 14
LAST_STEPS = 10
ADAPTIVE = ("mpc", "optimal")
"""The adaptive controllers the properties are checked for, each at its defaults."""
BETA_FACTOR = 4.0
"""P4's larger ``beta / alpha``: the controller's default ``beta`` times this."""
ADAPTIVE_DAMPING_ON = "velocity_error"
"""Both adaptive controllers' default damping law (:mod:`controller.model.impedance`)."""
FIXED_TRIALS = (f"fixed-{why.STIFF_NM_PER_RAD:g}", f"fixed-{why.SOFT_NM_PER_RAD:g}")
ALL_TRIALS = (*(f"{c}{v}" for c in ADAPTIVE for v in ("", "-beta-x4")), *FIXED_TRIALS)
"""Every trial a point may run."""

IMPAIRMENT = ("mild", "moderate", "severe")
E_RMS_TOLERANCE_DEG = 0.1
"""P2's margin. A patient who hardly needs help (healthy, active, 1.5 km/h, no damping, the
full exoskeleton) is given less than K = 20 and tracks 0.02-0.04 deg worse than it; the margin
is about twice the spread of E_RMS between seeds."""

FULL = {
    "speed_kmh": (1.5, 2.5, 3.5),
    "damping_nms_per_rad": (0.0, 2.0, 5.0),
    "preset": ("healthy", "mild", "moderate", "severe"),
    "participation": ("active", "passive"),
    "seed": (1, 2, 3),
    "exoskeleton": ("knee", "full"),
}
"""The whole grid (``make grid``): 432 points, 2592 trials (about 4 min with two worker
processes on a 2-core machine, 1-1.5 min per speed)."""


@dataclass(frozen=True, slots=True, order=True)
class GridPoint:
    """One patient and setting of the grid."""

    speed_kmh: float
    damping_nms_per_rad: float
    preset: str
    participation: str
    seed: int
    exoskeleton: str


@dataclass(frozen=True, slots=True)
class TrialMetrics:
    """What the properties read from one trial."""

    stiffness_mean_nm_per_rad: float
    e_rms_deg: float
    assistive_torque_rms_nm: float
    robot_torque_rms_nm: float
    stiffness_step_sd_nm_per_rad: float = 0.0
    """Standard deviation over the last steps of each step's mean stiffness: how far the
    controller's own choice moves from step to step (a P3 tie is within it)."""
    assistive_torque_step_sd_nm: float = 0.0
    """The same for each step's spring torque RMS."""


@dataclass(frozen=True, slots=True)
class Violation:
    """One failed comparison: which property, where, the numbers compared, and why it is no
    failure of assist-as-needed where a checked criterion says so."""

    prop: str
    where: str
    values: tuple[float, ...]
    explanation: str = ""
    """The criterion that holds, in words (:mod:`controller.sim.property_explanations`);
    empty: unexplained."""

    @property
    def explained(self) -> bool:
        return bool(self.explanation)


@dataclass(slots=True)
class PropertyReport:
    """Checks and failures per property."""

    checked: dict[str, int] = field(default_factory=dict)
    failures: list[Violation] = field(default_factory=list)

    def failed(self, prop: str) -> int:
        return sum(v.prop == prop for v in self.failures)

    def explained(self, prop: str) -> int:
        """Failures of ``prop`` with a reason a checked criterion gives."""
        return sum(v.prop == prop and v.explained for v in self.failures)

    @property
    def unexplained(self) -> list[Violation]:
        """The failures no criterion explains: what ``make grid`` and the sample fail on."""
        return [v for v in self.failures if not v.explained]

    def as_dict(self) -> dict[str, Any]:
        return {
            "checked": dict(self.checked),
            "failed": {p: self.failed(p) for p in self.checked},
            "explained": {p: self.explained(p) for p in self.checked},
            "failures": [asdict(v) | {"explained": v.explained} for v in self.failures],
        }


def grid_points(axes: dict[str, Sequence[Any]] | None = None) -> list[GridPoint]:
    """Every combination of ``axes`` (default :data:`FULL`; missing axes take FULL's)."""
    merged = {**FULL, **(axes or {})}
    unknown = sorted(set(merged) - set(FULL))
    if unknown:
        raise ConfigError(f"grid.{unknown[0]}: unknown axis; allowed: {', '.join(FULL)}")
    names = list(FULL)
    return [GridPoint(*values) for values in itertools.product(*(merged[n] for n in names))]


def sample_points() -> list[GridPoint]:
    """A representative sample for the normal test suite (72 trials, 1-2 min on 2 cores): the
    knee at the slow end with the product's damping and at the fast end with the most damping,
    the full exoskeleton in between without damping; every impairment level, both
    participations."""
    points: list[GridPoint] = []
    for speed, damping, exo, seed in (
        (1.5, 2.0, "knee", 1),
        (3.5, 5.0, "knee", 2),
        (2.5, 0.0, "full", 3),
    ):
        points += grid_points(
            {
                "speed_kmh": (speed,),
                "damping_nms_per_rad": (damping,),
                "preset": IMPAIRMENT,
                "seed": (seed,),
                "exoskeleton": (exo,),
            }
        )
    return points


def run_trial(job: tuple[GridPoint, str, int]) -> TrialMetrics:
    """One trial of one point (top level, so worker processes can run it)."""
    from controller.control.base import Controller, FixedImpedance
    from controller.control.mpc import StiffnessMPC
    from controller.control.optimal import PerStepOptimal
    from controller.model.exoskeleton import Exoskeleton
    from controller.model.gait import GaitReference
    from controller.sim.metrics import assistive_torque_per_step_nm, average, joint_metrics
    from controller.sim.simulator import Simulator
    from controller.system.patient import Patient
    from controller.system.setup import SimulationSetup

    point, trial, steps = job
    exo = Exoskeleton.named(point.exoskeleton)
    setup = SimulationSetup(
        exoskeleton=exo,
        gait=GaitReference.from_dataset(speed_kmh=point.speed_kmh),
        patient=Patient.from_preset(point.preset, point.participation),
        seed=point.seed,
    )
    b = point.damping_nms_per_rad
    controller: Controller
    kind, _, variant = trial.partition("-")
    if kind in ADAPTIVE and variant in ("", "beta-x4"):
        cls = StiffnessMPC if kind == "mpc" else PerStepOptimal
        beta = BETA_FACTOR * cls().params.beta if variant else cls().params.beta
        controller = cls(damping_nms_per_rad=b, beta=beta)
    elif kind == "fixed" and variant in ("80", "20"):
        # the adaptive controllers' damping law, so the bounds differ from them in K alone
        controller = FixedImpedance(float(variant), b, damping_on=ADAPTIVE_DAMPING_ON)
    else:
        raise ConfigError(f"grid trial {trial!r}: allowed: {', '.join(ALL_TRIALS)}")
    result = Simulator(setup, controller).run(steps)
    active = exo.active_mask
    per_joint = joint_metrics(
        result.q_desired_rad, result.q_rad, result.tau_user_nm, result.tau_robot_nm, LAST_STEPS
    )
    headline = average(per_joint, exo.active_joints)
    spring_steps = assistive_torque_per_step_nm(
        result.q_desired_rad, result.q_rad, result.robot_stiffness_nm_per_rad, LAST_STEPS
    )[:, active].mean(axis=1)
    k_r = result.robot_stiffness_nm_per_rad[-LAST_STEPS:]
    k = k_r.mean(axis=(0, 1))
    k_steps = k_r.mean(axis=1)[:, active].mean(axis=1)
    return TrialMetrics(
        stiffness_mean_nm_per_rad=float(k[active].mean()),
        e_rms_deg=headline.e_rms_deg,
        assistive_torque_rms_nm=float(spring_steps.mean()),
        robot_torque_rms_nm=headline.tau_robot_rms_nm,
        stiffness_step_sd_nm_per_rad=float(k_steps.std(ddof=1)),
        assistive_torque_step_sd_nm=float(spring_steps.std(ddof=1)),
    )


Results = dict[tuple[GridPoint, str], TrialMetrics]


def grid_trials(controllers: Sequence[str] = ADAPTIVE) -> tuple[str, ...]:
    """The trials of each point: each adaptive controller at its defaults and with ``beta``
    :data:`BETA_FACTOR` times larger, and the fixed bounds.

    Raises:
        ConfigError: a controller that is not one of :data:`ADAPTIVE`.
    """
    unknown = sorted(set(controllers) - set(ADAPTIVE))
    if unknown:
        raise ConfigError(f"grid.controllers: {unknown[0]!r}; allowed: {', '.join(ADAPTIVE)}")
    return (*(f"{c}{v}" for c in controllers for v in ("", "-beta-x4")), *FIXED_TRIALS)


def run_grid(
    points: Iterable[GridPoint],
    steps: int = STEPS,
    workers: int = MAX_WORKERS,
    progress: Callable[[int, int], None] | None = None,
    *,
    executor: str = "local",
    scheduler: str | None = None,
    controllers: Sequence[str] = ADAPTIVE,
) -> Results:
    """Every trial of every point, on the cohort studies' engine
    (:func:`controller.sim.cohort.map_work`): up to ``workers`` local processes (at most 2
    here: the machine is shared), or Dask with ``executor = "dask"``; ``progress(done,
    total)`` after each.

    Raises:
        ConfigError: ``workers`` outside 1-2 locally or ``steps`` below :data:`LAST_STEPS`.
    """
    from controller.sim.cohort import map_work

    if executor == "local" and not (1 <= workers <= MAX_WORKERS):
        raise ConfigError(f"grid.workers = {workers}: allowed range is 1-{MAX_WORKERS}")
    if steps < LAST_STEPS:
        raise ConfigError(f"grid.steps = {steps}: at least {LAST_STEPS}")
    trials = grid_trials(controllers)
    jobs = [(p, t, steps) for p in points for t in trials]
    metrics = map_work(
        run_trial,
        jobs,
        executor=executor,
        workers=workers,
        scheduler=scheduler,
        progress=progress,
    )
    return {(job[0], job[1]): m for job, m in zip(jobs, metrics, strict=True)}


def _where(p: GridPoint, **changed: Any) -> str:
    fields = asdict(p) | changed
    return ", ".join(f"{k}={v}" for k, v in fields.items())


def check_properties(results: Results) -> PropertyReport:
    """P1-P4 (module docstring) for every adaptive controller that ran, over every point whose
    comparison partners ran; a failure's ``where`` names the controller."""
    report = PropertyReport(checked={"P1": 0, "P2": 0, "P3": 0, "P4": 0})
    points = sorted({p for p, _ in results})
    ran = {t for _, t in results}
    for kind in (k for k in ADAPTIVE if k in ran):
        _check_controller(results, kind, points, report)
    return report


def _check_controller(
    results: Results, kind: str, points: list[GridPoint], report: PropertyReport
) -> None:
    """P1-P4 of controller ``kind`` into ``report``, each failure with its explanation."""
    have = set(points)
    stiff, soft = FIXED_TRIALS
    error_tolerance = _error_tolerance_deg(kind)

    def m(p: GridPoint, trial: str = kind) -> TrialMetrics:
        return results[(p, trial)]

    seeds = sorted({q.seed for q in points})

    def over_seeds(p: GridPoint, trial: str = kind) -> list[TrialMetrics]:
        """``trial`` at ``p`` for every seed that ran (a P3 tie's spread, P1's seed mean)."""
        same = (replace(p, seed=s) for s in seeds)
        return [results[(q, trial)] for q in same if (q, trial) in results]

    def trials(p: GridPoint) -> why.Trials:
        own, k80, k20 = m(p), m(p, stiff), m(p, soft)
        others = over_seeds(p)
        return why.Trials(
            stiffness_nm_per_rad=own.stiffness_mean_nm_per_rad,
            e_rms_deg=own.e_rms_deg,
            spring_torque_nm=own.assistive_torque_rms_nm,
            fixed80_e_rms_deg=k80.e_rms_deg,
            fixed20_e_rms_deg=k20.e_rms_deg,
            fixed80_spring_torque_nm=k80.assistive_torque_rms_nm,
            stiffness_step_sd_nm_per_rad=own.stiffness_step_sd_nm_per_rad,
            spring_torque_step_sd_nm=own.assistive_torque_step_sd_nm,
            fixed80_spring_torque_step_sd_nm=k80.assistive_torque_step_sd_nm,
            seed_stiffness_nm_per_rad=tuple(o.stiffness_mean_nm_per_rad for o in others),
            seed_spring_torque_nm=tuple(o.assistive_torque_rms_nm for o in others),
            seed_e_rms_deg=tuple(o.e_rms_deg for o in others),
            seed_fixed80_e_rms_deg=tuple(o.e_rms_deg for o in over_seeds(p, stiff)),
        )

    def where(p: GridPoint, **changed: Any) -> str:
        return _where(p, controller=kind, **changed)

    for p in points:
        if (p, kind) not in results:
            continue
        own = m(p)
        if p.participation == "active":
            passive = replace(p, participation="passive")
            if passive in have:
                report.checked["P1"] += 1
                k_a, k_p = own.stiffness_mean_nm_per_rad, m(passive).stiffness_mean_nm_per_rad
                if not k_p > k_a:
                    reason = why.explain_p1(trials(p), trials(passive), E_RMS_TOLERANCE_DEG)
                    report.failures.append(
                        Violation(
                            "P1", where(p, participation="active/passive"), (k_a, k_p), reason
                        )
                    )
        e80, e20 = m(p, stiff).e_rms_deg, m(p, soft).e_rms_deg
        report.checked["P2"] += 1
        tol = E_RMS_TOLERANCE_DEG
        if not (e80 - tol <= own.e_rms_deg <= e20 + tol):
            reason = why.explain_p2(trials(p), tol, error_tolerance)
            report.failures.append(Violation("P2", where(p), (e80, own.e_rms_deg, e20), reason))
        if p.participation == "active" and p.preset in IMPAIRMENT[:-1]:
            worse = replace(p, preset=IMPAIRMENT[IMPAIRMENT.index(p.preset) + 1])
            if worse in have:
                report.checked["P3"] += 1
                for name in ("stiffness_mean_nm_per_rad", "assistive_torque_rms_nm"):
                    mild, bad = getattr(own, name), getattr(m(worse), name)
                    if not bad >= mild:
                        reason = why.explain_p3(trials(p), trials(worse), name)
                        report.failures.append(
                            Violation(
                                "P3",
                                where(p, preset=f"{p.preset}<{worse.preset}", metric=name),
                                (mild, bad),
                                reason,
                            )
                        )
        report.checked["P4"] += 1
        k1 = own.stiffness_mean_nm_per_rad
        k4 = m(p, f"{kind}-beta-x4").stiffness_mean_nm_per_rad
        if not k4 <= k1:
            report.failures.append(Violation("P4", where(p), (k1, k4)))


def _error_tolerance_deg(kind: str) -> float:
    """The error the controller's cost is told to accept, at its defaults (P2's reason)."""
    from controller.control.mpc import StiffnessMPC
    from controller.control.optimal import PerStepOptimal

    cls = StiffnessMPC if kind == "mpc" else PerStepOptimal
    return float(cls().params.error_tolerance_deg)


def summary_table(results: Results) -> dict[str, dict[str, float]]:
    """Mean over seeds and speeds of each trial's stiffness and E_RMS, per (exoskeleton,
    damping, participation): the grid's table in docs/reproducing-the-seed.md."""
    groups: dict[str, list[TrialMetrics]] = {}
    for (p, trial), metrics in results.items():
        key = f"{p.exoskeleton}|{p.damping_nms_per_rad:g}|{p.participation}|{trial}"
        groups.setdefault(key, []).append(metrics)
    return {
        key: {
            "stiffness_mean_nm_per_rad": float(np.mean([x.stiffness_mean_nm_per_rad for x in v])),
            "e_rms_deg": float(np.mean([x.e_rms_deg for x in v])),
            "assistive_torque_rms_nm": float(np.mean([x.assistive_torque_rms_nm for x in v])),
            "n": float(len(v)),
        }
        for key, v in sorted(groups.items())
    }


def markdown_report(results: Results, report: PropertyReport) -> str:
    """The properties' counts and the grid's means as Markdown (docs/reproducing-the-seed.md, ``make grid``)."""
    names = {
        "P1": "passive > active, mean K",
        "P2": "K = 80 ≤ E_RMS ≤ K = 20",
        "P3": "severe ≥ moderate ≥ mild (K and spring torque)",
        "P4": "β × 4 never stiffer",
    }
    n_points = len({p for p, _ in results})
    lines = [f"{n_points} points, {len(results)} trials", ""]
    lines += [
        "| property | checked | failed | explained | unexplained |",
        "| --- | --- | --- | --- | --- |",
    ]
    for prop, label in names.items():
        failed, explained = report.failed(prop), report.explained(prop)
        lines.append(
            f"| {prop} {label} | {report.checked[prop]} | {failed} | {explained} | "
            f"{failed - explained} |"
        )
    table = summary_table(results)
    lines += [
        "",
        "| exoskeleton | damping | participation | MPC K | MPC E_RMS | K=80 E_RMS | K=20 E_RMS |",
    ]
    lines += ["| --- | --- | --- | --- | --- | --- | --- |"]
    seen = sorted({k.rsplit("|", 1)[0] for k in table})
    for group in seen:
        exo, damping, participation = group.split("|")
        mpc, k80, k20 = (table[f"{group}|{t}"] for t in ("mpc", "fixed-80", "fixed-20"))
        lines.append(
            f"| {exo} | {damping} | {participation} | {mpc['stiffness_mean_nm_per_rad']:.1f} | "
            f"{mpc['e_rms_deg']:.2f} | {k80['e_rms_deg']:.2f} | {k20['e_rms_deg']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m controller.sim.properties [--sample] [--json FILE] [--executor local|dask]
    [--workers N] [--scheduler ADDRESS]``: run the grid, print the Markdown report (``make
    grid`` runs the whole grid; on Dask the same grid runs on a cluster unchanged)."""
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(prog="python -m controller.sim.properties")
    parser.add_argument("--sample", action="store_true", help="the test suite's sample only")
    parser.add_argument("--json", metavar="FILE", help="also write every trial's metrics")
    parser.add_argument("--executor", choices=("local", "dask"), default="local")
    parser.add_argument("--workers", type=int, default=MAX_WORKERS)
    parser.add_argument("--scheduler", default=None, help="a Dask scheduler's address")
    args = parser.parse_args(argv)
    points = sample_points() if args.sample else grid_points()

    def progress(done: int, total: int) -> None:
        if done % 20 == 0 or done == total:
            print(f"{done}/{total} trials", file=sys.stderr, flush=True)

    results = run_grid(
        points,
        workers=args.workers,
        progress=progress,
        executor=args.executor,
        scheduler=args.scheduler,
    )
    report = check_properties(results)
    print(markdown_report(results, report))
    for v in report.failures:
        because = f" (explained: {v.explanation})" if v.explained else " (unexplained)"
        print(f"{v.prop} failed at {v.where}: {', '.join(f'{x:.3f}' for x in v.values)}{because}")
    if args.json:
        rows = [asdict(p) | {"trial": t} | asdict(m) for (p, t), m in results.items()]
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"trials": rows, "report": report.as_dict()}, f, indent=1)


if __name__ == "__main__":
    main()
