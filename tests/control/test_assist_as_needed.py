"""Assist-as-needed beyond the seed's exact settings (issue 17).

* the cause: the seed's whole-torque effort inverts the MPC at the product's damping;
* properties P1-P4 of :mod:`controller.sim.properties` on a sample of the grid (the whole
  grid: ``make grid``, marker ``study``);
* a patient who recovers or tires within a session (``[patient] schedule``);
* the per-tick explanation under both formulations.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.control.mpc import StiffnessMPC
from controller.errors import ConfigError
from controller.model.gait import ReferenceSample
from controller.model.impedance import SEED_DAMPING_ON
from controller.sim.properties import (
    ADAPTIVE,
    LAST_STEPS,
    GridPoint,
    PropertyReport,
    Results,
    check_properties,
    grid_points,
    markdown_report,
    run_grid,
    sample_points,
)
from controller.sim.property_explanations import Trials, explain_p1, explain_p2, explain_p3
from controller.sim.scenario import ScenarioError, load_scenario
from controller.sim.simulator import Simulator
from controller.sim.summary import summarize
from controller.system.patient import Patient, ScheduledChange
from controller.system.setup import SimulationSetup
from controller.types import JointState


def knee_stiffness(cost: str, participation: str, steps: int = 16) -> float:
    """Mean knee stiffness of the last steps: the issue's run (healthy, seed 3, damping 2); the
    seed's cost with the seed's damping law, whose damper on the joint's velocity it cancels."""
    setup = SimulationSetup(patient=Patient.from_preset("healthy", participation), seed=3)
    law = SEED_DAMPING_ON if cost == "seed" else "velocity_error"
    result = Simulator(setup, StiffnessMPC(cost=cost, damping_on=law)).run(steps)
    return float(result.robot_stiffness_nm_per_rad[-LAST_STEPS:, :, 1].mean())


def test_seed_cost_inverts_at_the_default_damping_and_the_assist_cost_does_not() -> None:
    seed_active, seed_passive = knee_stiffness("seed", "active"), knee_stiffness("seed", "passive")
    assert seed_active > 2.0 * seed_passive  # the 122 vs 32 (40 steps)
    assist_active = knee_stiffness("assist", "active")
    assist_passive = knee_stiffness("assist", "passive")
    assert assist_passive > 1.1 * assist_active


# -- properties on the grid ----------------------------------------------------------------


def _failures(report: PropertyReport, prop: str) -> list[str]:
    return [f"{v.where}: {v.values}" for v in report.failures if v.prop == prop]


@pytest.fixture(scope="module")
def sample() -> tuple[Results, PropertyReport]:
    results = run_grid(sample_points(), workers=2)
    return results, check_properties(results)


@pytest.mark.parametrize("controller", ADAPTIVE)
@pytest.mark.parametrize("prop", ["P1", "P2", "P3", "P4"])
def test_each_adaptive_controller_holds_the_property_on_the_sample(
    sample: tuple[Results, PropertyReport], prop: str, controller: str
) -> None:
    """Every failure must be explained by its point's own fixed trials
    (:mod:`controller.sim.property_explanations`); the sample has such failures at 3.5 km/h
    with 5 N m s/rad (docs/science.md)."""
    _, report = sample
    assert report.checked[prop] >= 12  # the sample really compares something, both controllers
    unexplained = [
        f"{v.where}: {v.values}"
        for v in report.unexplained
        if v.prop == prop and _fields(v.where)["controller"] == controller
    ]
    assert not unexplained


def _fields(where: str) -> dict[str, str]:
    """A failure's ``where`` (``name=value, ...``) as a dict."""
    return dict(part.split("=", 1) for part in where.split(", "))


def test_the_property_checks_can_fail(sample: tuple[Results, PropertyReport]) -> None:
    """Swap the passive and active patients' adaptive trials: P1 must then fail everywhere."""
    results, original = sample
    swapped = dict(results)
    for (point, trial), metrics in results.items():
        if trial in ADAPTIVE:
            swapped[(replace(point, participation=_other(point)), trial)] = metrics
    report = check_properties(swapped)
    held = report.checked["P1"] - len(_failures(original, "P1"))  # those now swapped must fail
    assert len(_failures(report, "P1")) >= held > 0


def _other(point: GridPoint) -> str:
    return "passive" if point.participation == "active" else "active"


def test_the_explanations_can_fail(sample: tuple[Results, PropertyReport]) -> None:
    """The sample's P1 and P3 failures are explained by their fixed trials; change only those
    and the same failures (the adaptive trials are untouched) must become unexplained. P1:
    let both fixed robots track every patient perfectly: then stiffness buys anyone given less
    all the tracking it lacks, and no need-based reason holds. P3: each impairment level's K = 20 trial tracks one degree worse per level, so the
    more impaired patient tracks worse under K = 20 and gains more from stiffness."""
    results, original = sample
    levels = {"mild": 0.0, "moderate": 1.0, "severe": 2.0}
    p1 = dict(results)
    p3 = dict(results)
    for (point, trial), metrics in results.items():
        if trial.startswith("fixed-"):
            p1[(point, trial)] = replace(metrics, e_rms_deg=0.0)
        if trial == "fixed-20":
            worse = metrics.e_rms_deg + levels.get(point.preset, 0.0)
            p3[(point, trial)] = replace(metrics, e_rms_deg=worse)
    for prop, changed in (("P1", p1), ("P3", p3)):
        explained = [
            v
            for v in original.failures
            if v.prop == prop and v.explained and not v.explanation.startswith("a tie")
        ]
        assert explained, prop  # the sample has failures these criteria explain
        after = {v.where: v for v in check_properties(changed).failures if v.prop == prop}
        for v in explained:
            assert v.where in after and not after[v.where].explained, v.where


def test_each_explanation_is_a_checked_criterion() -> None:
    """The P1, P2 and P3-tie reasons hold only where their numbers say so."""
    base = Trials(30.0, 4.0, 2.0, 4.5, 6.0, 7.0, 1.0, 0.2)
    needy = replace(base, fixed20_e_rms_deg=5.0, fixed80_e_rms_deg=3.0)  # tracks worse, K = 80
    assert explain_p1(needy, base, 0.1)  # passive (base) tracks better than its own K = 80
    assert not explain_p1(needy, replace(base, e_rms_deg=4.7), 0.1)  # worse than K = 80 + 0.1,
    # and than the active one (needy tracks 4.0)
    assert explain_p1(needy, replace(base, e_rms_deg=4.55), 0.1)  # within P2's margin
    # beyond the margin at this seed, within it on average over the point's seeds
    seeds = {"seed_e_rms_deg": (4.7, 4.5, 4.55), "seed_fixed80_e_rms_deg": (4.5, 4.55, 4.5)}
    assert explain_p1(needy, replace(base, e_rms_deg=4.7, **seeds), 0.1)
    beyond = {**seeds, "seed_e_rms_deg": (4.7, 4.75, 4.65)}
    assert not explain_p1(needy, replace(base, e_rms_deg=4.7, **beyond), 0.1)
    one = {"seed_e_rms_deg": (4.7,), "seed_fixed80_e_rms_deg": (4.5,)}
    assert not explain_p1(needy, replace(base, e_rms_deg=4.7, **one), 0.1)  # needs two seeds
    assert explain_p2(base, 0.1, 5.0)  # better than K = 80 with less K and spring torque
    assert not explain_p2(replace(base, spring_torque_nm=7.5), 0.1, 5.0)  # more torque
    assert not explain_p2(replace(base, stiffness_nm_per_rad=90.0), 0.1, 5.0)  # stiffer
    soft = replace(base, stiffness_nm_per_rad=15.0, e_rms_deg=6.5)  # worse than K = 20
    assert explain_p2(soft, 0.1, 7.0) and not explain_p2(soft, 0.1, 5.0)  # within tolerance
    assert not explain_p2(replace(soft, stiffness_nm_per_rad=25.0), 0.1, 7.0)
    worse = replace(base, stiffness_nm_per_rad=29.5, fixed80_e_rms_deg=4.0, fixed20_e_rms_deg=6.6)
    assert "tie" in explain_p3(base, worse, "stiffness_mean_nm_per_rad")  # 0.5 < sd 1.0
    assert not explain_p3(
        base, replace(worse, stiffness_nm_per_rad=28.0), "stiffness_mean_nm_per_rad"
    )
    assert not explain_p3(base, replace(worse, spring_torque_nm=1.5), "assistive_torque_rms_nm")


def _three_presets_over_seeds(
    moderate_k: float, severe_k: float, seeds: tuple[int, ...] = (1, 2, 3)
) -> Results:
    """Grid results of the per-step optimum at one setting, active patients, where the severe
    patient tracks worse under both fixed stiffnesses and gains more from stiffness (neither
    need criterion holds), no step-to-step spread (no step tie), its spring torque in order,
    and each seed's stiffness ``moderate_k`` / ``severe_k`` moved by the same draw offset
    (seed-to-seed standard deviation 0.4 N m/rad)."""
    from controller.sim.properties import TrialMetrics

    offsets = {1: -0.4, 2: 0.0, 3: 0.4}
    stiffness = {"mild": 18.0, "moderate": moderate_k, "severe": severe_k}
    level = {"mild": 0.0, "moderate": 1.0, "severe": 2.0}
    results: Results = {}
    for preset in ("mild", "moderate", "severe"):
        for seed in seeds:
            p = GridPoint(2.5, 5.0, preset, "active", seed, "knee")
            k = stiffness[preset] + offsets[seed]
            own = TrialMetrics(k, 5.0 + level[preset], 2.0 + level[preset], 3.0)
            results[(p, "optimal")] = own
            results[(p, "optimal-beta-x4")] = replace(own, stiffness_mean_nm_per_rad=k - 5.0)
            results[(p, "fixed-80")] = TrialMetrics(80.0, 4.0 + level[preset], 6.0, 6.0)
            results[(p, "fixed-20")] = TrialMetrics(20.0, 6.0 + 2 * level[preset], 2.0, 2.0)
    return results


def test_a_tie_between_seeds_is_within_the_seed_to_seed_spread_and_can_fail() -> None:
    """P3's seed tie: the severe patient gets less stiffness than the moderate one at every
    seed. 0.2 N m/rad less on average, within the seeds' spread (0.4): a tie; 1.0 less, or
    a single seed (no spread to compare with): unexplained."""

    def p3(results: Results) -> list[tuple[bool, str]]:
        report = check_properties(results)
        return [(v.explained, v.explanation) for v in report.failures if v.prop == "P3"]

    tie = p3(_three_presets_over_seeds(22.0, 21.8))
    assert len(tie) == 3 and all(ok and "between seeds" in why for ok, why in tie)
    assert "0.40" in tie[0][1]  # the spread it states is the seeds' own
    apart = p3(_three_presets_over_seeds(22.0, 21.0))
    assert len(apart) == 3 and not any(ok for ok, _ in apart)
    alone = p3(_three_presets_over_seeds(22.0, 21.8, seeds=(1,)))
    assert len(alone) == 1 and not alone[0][0]


def test_grid_refuses_more_than_two_workers() -> None:
    with pytest.raises(ConfigError, match=r"grid\.workers"):
        run_grid(sample_points()[:1], workers=3)
    with pytest.raises(ConfigError, match=r"grid\.speed"):
        grid_points({"speed": (1.0,)})


@pytest.mark.study
def test_default_mpc_holds_every_property_on_the_whole_grid() -> None:
    """``make grid``: 432 points (speeds 1.5-3.5 km/h, damping 0-5, four presets, active and
    passive, three seeds, knee and full exoskeleton), 2592 trials, both adaptive controllers.
    Strict: every failure must be explained by its point's own fixed trials (docs/science.md
    gives the counts)."""
    results = run_grid(grid_points(), workers=2)
    report = check_properties(results)
    print(markdown_report(results, report))
    assert not report.unexplained, [f"{v.prop} {v.where}: {v.values}" for v in report.unexplained]


# -- a patient who changes within the session ----------------------------------------------


def scheduled_run(first: str, then: str, seed: int = 1) -> dict:
    scenario = load_scenario(
        None,
        {
            "steps": 36,
            "seed": seed,
            "controller": {"kind": "mpc"},
            "patient": {
                "schedule": [
                    {"from_step": 0, "preset": first},
                    {"from_step": 18, "preset": then},
                ]
            },
        },
    )
    result = Simulator(scenario.setup, scenario.make_controller()).run(scenario.steps)
    return summarize(result, scenario.preset)


def _segments(summary: dict) -> tuple[float, float]:
    first, then = summary["patient_schedule"]
    key = "robot_stiffness_last_steps_mean_nm_per_rad"
    return first[key]["knee"], then[key]["knee"]


def test_mpc_withdraws_assistance_when_the_patient_recovers() -> None:
    severe, mild = _segments(scheduled_run("severe", "mild"))
    assert mild <= 0.85 * severe  # measured: 30.7 -> 24.6 N m/rad


def test_mpc_adds_assistance_back_when_the_patient_tires() -> None:
    mild, severe = _segments(scheduled_run("mild", "severe"))
    assert mild <= 0.85 * severe  # measured: 23.7 -> 31.2 N m/rad


def test_schedule_changes_the_drawn_patient_at_its_step() -> None:
    patient = Patient.from_preset(
        "moderate",
        schedule=(ScheduledChange(3, "severe"), ScheduledChange(5, "mild", "passive")),
    )
    assert patient.at_step(2).joints == patient.joints  # before the first change
    assert patient.at_step(3).joints["knee"].stiffness_nm_per_rad == ((60.0, 80.0), (30.0, 50.0))
    assert patient.at_step(4).participation == "active"
    assert patient.at_step(99).participation == "passive"
    rng = np.random.default_rng(0)
    actuated = np.array([False, True, False])
    assert np.all(patient.at_step(5).draw(rng, actuated).stiffness_nm_per_rad[1] == 0.0)


@pytest.mark.parametrize(
    ("schedule", "message"),
    [
        (
            [{"from_step": 5, "preset": "mild"}, {"from_step": 5, "preset": "severe"}],
            r"patient\.schedule\[1\]\.from_step = 5: must be greater",
        ),
        ([{"from_step": 0, "preset": "weak"}], r"patient\.schedule\[0\]\.preset = 'weak'"),
        ([{"from_step": -2, "preset": "mild"}], r"patient\.schedule\[0\]\.from_step = -2"),
        (
            [{"from_step": 0, "preset": "mild", "participation": "tired"}],
            r"patient\.schedule\[0\]\.participation = 'tired': allowed values are active, passive",
        ),
        ([{"from_step": 0, "preset": "mild", "pace": 1}], r"allowed here: from_step, preset"),
    ],
)
def test_bad_schedules_name_the_field(schedule: list, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_scenario(None, {"patient": {"schedule": schedule}})


# -- the explanation -----------------------------------------------------------------------


class _Recording(StiffnessMPC):
    """The MPC, keeping the knee's explanation of every tick."""

    def __init__(self, **kw: object) -> None:
        super().__init__(**kw)  # type: ignore[arg-type]
        self.knee: list[tuple[int, str, float]] = []

    def step(self, state: JointState, reference: ReferenceSample, dt_s: float) -> np.ndarray:
        tau = super().step(state, reference, dt_s)
        why = self.explanation
        assert why is not None
        self.knee.append((int(why.stiffness_change_sign[1]), why.driver[1], why.effort_gradient[1]))
        return tau


def explained_run(cost: str) -> list[tuple[int, str, float]]:
    """The knee's explanations; the seed's cost with the seed's damping law (the inversion is
    its damper on the joint's velocity)."""
    mpc = _Recording(cost=cost, damping_on=SEED_DAMPING_ON if cost == "seed" else "velocity_error")
    setup = SimulationSetup(patient=Patient.from_preset("healthy", "active"), seed=3)
    Simulator(setup, mpc).run(6)
    return mpc.knee[len(mpc.knee) // 4 :]  # once the stiffness has left its start value


def test_explanation_shows_the_seed_effort_asking_for_stiffness() -> None:
    ticks = explained_run("seed")
    by_effort_stiffer = [t for t in ticks if t[0] > 0 and t[1] == "effort"]
    assert len(by_effort_stiffer) > 0.03 * len(ticks)  # measured: 8 % of the ticks
    assert all(t[2] < 0 for t in by_effort_stiffer)


def test_explanation_under_the_assist_cost_effort_only_ever_softens() -> None:
    ticks = explained_run("assist")
    assert all(g > 0 for _, _, g in ticks)
    assert not [t for t in ticks if t[0] > 0 and t[1] == "effort"]
    drivers = {d for s, d, _ in ticks if s != 0}
    assert drivers == {"tracking", "effort"}  # both terms move it, each its own way
    mpc = _Recording()
    Simulator(SimulationSetup(seed=1), mpc).run(1)
    assert mpc.explanation is not None
    sentence = mpc.explanation.describe(1)
    assert sentence.startswith(("stiffer", "softer")) and mpc.explanation.describe(0) == (
        "stiffness held"
    )
