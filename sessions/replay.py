"""What-if replay: a recorded session re-simulated under other weights or another controller.

The patient of the replay is the recorded one, step by step: at each step the simulated
patient uses the stiffness and damping stored for that step (per joint and sub-phase: the
estimator's for a live session, the simulator's draw for a simulated one; a value nothing
estimated carries the joint's previous step forward, or the preset's mid-range before the
first). Everything else is the session's own set-up (exoskeleton, speed, body size, seed),
so a replay under the recorded controller and weights predicts the recorded metrics, and
one under other settings predicts what they would have changed.

Two halves, so the server can run the simulation outside its own process:
:func:`plan_replay` reads the store and returns a :class:`ReplayPlan` (plain, picklable
data); :func:`run_replay` simulates it and returns the JSON object that
``exotutor replay --json`` prints and ``GET /api/replays/{id}`` holds. Metrics are seed 002
eqs. 5.1-5.3 over the last 10 steps, averaged over the actuated joints, for both columns.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from controller.errors import ConfigError
from controller.model.conventions import JOINTS
from controller.model.exoskeleton import CONFIGURATIONS
from controller.sim.metrics import LAST_STEPS
from controller.system.patient import PRESETS
from sessions.errors import StoreConfigError
from sessions.models import TherapySession
from sessions.progress import active_joints, present_joints, step_series
from sessions.repository import get_session

METRICS = ("e_rms_deg", "tau_user_rms_nm", "tau_robot_rms_nm")
WEIGHTS = ("alpha", "beta")


@dataclass(frozen=True, slots=True)
class ReplayPlan:
    """Everything a replay simulates, read from the store (no database needed to run it)."""

    session_id: int
    scenario: dict[str, Any]  # scenario tables, controller included
    controller_kind: str
    controller_params: dict[str, Any]
    stiffness_nm_per_rad: NDArray[np.float64]  # (steps, 3 joints, 2 sub-phases)
    damping_nms_per_rad: NDArray[np.float64]  # (steps, 3, 2)
    filled: int  # joint/sub-phase values not in the store (carried or from the preset)
    recorded: dict[str, Any]  # metrics, per joint, the stiffness, the controller
    recorded_series: dict[str, dict[str, list[float | None]]] = field(default_factory=dict)
    active: tuple[str, ...] = ()
    present: tuple[str, ...] = ()

    @property
    def steps(self) -> int:
        return int(self.stiffness_nm_per_rad.shape[0])


def _none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _session_scenario(session: TherapySession) -> dict[str, Any]:
    """The scenario tables the session ran with (an API session stores them whole; a
    simulated one its main settings), without the controller."""
    stored = dict(session.scenario or {})
    if isinstance(stored.get("raw"), Mapping):
        return {k: v for k, v in dict(stored["raw"]).items() if k != "controller"}
    raw: dict[str, Any] = {}
    for key in ("seed", "preset"):
        if stored.get(key) is not None:
            raw[key] = stored[key]
    if session.preset and "preset" not in raw:
        raw["preset"] = session.preset
    if session.exoskeleton_configuration in CONFIGURATIONS:
        raw["exoskeleton"] = {"configuration": session.exoskeleton_configuration}
    if stored.get("actuator") is not None:
        raw.setdefault("exoskeleton", {})["actuator"] = stored["actuator"]
    if stored.get("speed_kmh") is not None:
        raw["gait"] = {"speed_kmh": stored["speed_kmh"]}
    if stored.get("participation") is not None:
        raw["patient"] = {"participation": stored["participation"]}
    subject = {
        k: v
        for k, v in (("height_m", session.patient.height_m), ("mass_kg", session.patient.mass_kg))
        if v is not None
    }
    if subject:
        raw["subject"] = subject
    return raw


def _impedance(
    db: Session, session: TherapySession, preset: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """(steps, 3, 2) stiffness and damping per recorded step; and how many values were filled."""
    series = step_series(db, session.id)
    steps = sorted({int(s) for js in series.values() for s in js.step})
    if not steps:
        raise StoreConfigError(
            f"session {session.id} has no step metrics: there is no recorded patient to replay"
        )
    row = {s: i for i, s in enumerate(steps)}
    n = len(steps)
    k = np.full((n, 3, 2), np.nan)
    b = np.full((n, 3, 2), np.nan)
    for j, joint in enumerate(JOINTS):
        js = series.get(joint)
        if js is None:
            continue
        for i, s in enumerate(js.step):
            k[row[int(s)], j] = js.patient_stiffness_nm_per_rad[i]
            b[row[int(s)], j] = js.patient_damping_nms_per_rad[i]
    filled = int(np.isnan(k).sum() + np.isnan(b).sum())
    base = PRESETS.get(preset, PRESETS["moderate"])
    for j, joint in enumerate(JOINTS):
        imp = base[joint]
        for p in range(2):
            for arr, ranges in ((k, imp.stiffness_nm_per_rad), (b, imp.damping_nms_per_rad)):
                last = float(np.mean(ranges[p]))
                for i in range(n):
                    if np.isfinite(arr[i, j, p]):
                        last = float(arr[i, j, p])
                    else:
                        arr[i, j, p] = last
    return k, b, filled


def _recorded(
    db: Session, session: TherapySession, last: int
) -> tuple[dict[str, Any], dict[str, dict[str, list[float | None]]]]:
    series = step_series(db, session.id)
    active = active_joints(session.exoskeleton_configuration)
    per_joint: dict[str, dict[str, float | None]] = {}
    out_series: dict[str, dict[str, list[float | None]]] = {}
    for joint, js in series.items():
        tail = slice(-last, None)
        per_joint[joint] = {
            m: _none(float(np.nanmean(getattr(js, m)[tail])))
            if np.isfinite(getattr(js, m)[tail]).any()
            else None
            for m in METRICS
        }
        out_series[joint] = {
            "e_rms_deg": [_none(v) for v in js.e_rms_deg],
            "tau_robot_rms_nm": [_none(v) for v in js.tau_robot_rms_nm],
            "robot_stiffness_nm_per_rad": [_none(v) for v in js.robot_stiffness_nm_per_rad],
        }
    metrics = {m: _mean([per_joint[j][m] for j in active if j in per_joint]) for m in METRICS}
    stiffness = {
        j: _none(float(np.nanmean(series[j].robot_stiffness_nm_per_rad)))
        if j in series and np.isfinite(series[j].robot_stiffness_nm_per_rad).any()
        else None
        for j in active
    }
    params = dict(session.controller_params or {})
    return (
        {
            "controller": session.controller_kind,
            **{w: params.get(w) for w in WEIGHTS},
            "metrics": metrics,
            "per_joint": per_joint,
            "robot_stiffness_mean_nm_per_rad": stiffness,
        },
        out_series,
    )


def _mean(values: list[float | None]) -> float | None:
    finite = [v for v in values if v is not None]
    return float(np.mean(finite)) if finite else None


def _takes_weights(kind: str) -> bool:
    from controller.control.base import CONTROLLER_KINDS

    accepted = CONTROLLER_KINDS.accepted(CONTROLLER_KINDS.resolve(kind))
    return accepted is None or set(WEIGHTS) <= set(accepted)


def plan_replay(
    db: Session,
    session_id: int,
    *,
    alpha: float | None = None,
    beta: float | None = None,
    controller: str | None = None,
    params: Mapping[str, Any] | None = None,
) -> ReplayPlan:
    """What a replay of ``session_id`` will simulate, checked now (before any simulation).

    ``controller`` (default: the session's kind) keeps the session's parameters when it is the
    session's kind and starts from its defaults otherwise; ``alpha``/``beta`` (default: as
    recorded) and ``params`` then override them.

    Raises:
        NotFoundError: no such session.
        StoreConfigError: a session without step metrics.
        ConfigError: weights for a controller without them, or a value the core refuses
            (the message names the field and the allowed range).
    """
    from controller.sim.scenario import ScenarioError, build_scenario

    session = get_session(db, session_id)
    kind = controller or session.controller_kind
    ctrl: dict[str, Any] = (
        dict(session.controller_params or {}) if kind == session.controller_kind else {}
    )
    if (alpha is not None or beta is not None) and not _takes_weights(kind):
        raise ConfigError(
            f"alpha, beta: controller {kind!r} has no cost weights (mpc and optimal have)"
        )
    for name, value in (("alpha", alpha), ("beta", beta)):
        if value is not None:
            ctrl[name] = float(value)
    ctrl.update(dict(params or {}))
    raw = _session_scenario(session)
    preset = str(raw.get("preset", session.preset or "moderate"))
    k, b, filled = _impedance(db, session, preset)
    raw["steps"] = int(k.shape[0])
    raw["controller"] = {"kind": kind, **ctrl}
    try:
        build_scenario(raw)
    except ScenarioError as err:
        raise ConfigError(f"replay of session {session_id}: {err}") from None
    recorded, series = _recorded(db, session, LAST_STEPS)
    return ReplayPlan(
        session_id=session_id,
        scenario=raw,
        controller_kind=kind,
        controller_params=ctrl,
        stiffness_nm_per_rad=k,
        damping_nms_per_rad=b,
        filled=filled,
        recorded=recorded,
        recorded_series=series,
        active=active_joints(session.exoskeleton_configuration),
        present=present_joints(session.exoskeleton_configuration),
    )


def _replay_leg_class() -> type:
    """A simulated leg whose patient uses the recorded impedance of each step (built late:
    the simulator pulls in the numerical stack)."""
    from controller.system.leg import SimulatedLeg
    from controller.system.patient import StepImpedance

    class RecordedPatientLeg(SimulatedLeg):
        recorded: tuple[NDArray[np.float64], NDArray[np.float64]]

        def start_step(self, index: int) -> StepImpedance:
            super().start_step(index)  # the draw keeps the random streams as recorded
            k, b = self.recorded
            i = min(index, k.shape[0] - 1)
            self.impedance = StepImpedance(k[i].copy(), b[i].copy())
            return self.impedance

    return RecordedPatientLeg


def simulate_plan(plan: ReplayPlan) -> Any:
    """The replay's :class:`~controller.system.result.SimulationResult`."""
    from controller.sim.scenario import build_scenario
    from controller.sim.simulator import Simulator

    sc = build_scenario(plan.scenario)
    sim = Simulator(sc.setup, sc.make_controller())
    leg = _replay_leg_class()(sc.setup)
    leg.recorded = (plan.stiffness_nm_per_rad, plan.damping_nms_per_rad)
    sim.leg = leg  # the same set-up, so the same model the controller was attached to
    return sim.run(plan.steps)


def _per_step(result: Any, active: tuple[str, ...]) -> dict[str, dict[str, list[float]]]:
    """Predicted per-step values of each joint (whole swing: RMS over its ticks)."""
    err = np.degrees(result.q_desired_rad[None] - result.q_rad)
    out = {}
    for j, joint in enumerate(JOINTS):
        out[joint] = {
            "e_rms_deg": np.sqrt(np.mean(err[..., j] ** 2, axis=1)).tolist(),
            "tau_robot_rms_nm": np.sqrt(np.mean(result.tau_robot_nm[..., j] ** 2, axis=1)).tolist(),
            "robot_stiffness_nm_per_rad": np.mean(
                result.robot_stiffness_nm_per_rad[..., j], axis=1
            ).tolist(),
        }
    return {j: v for j, v in out.items() if j in active}


def run_replay(plan: ReplayPlan) -> dict[str, Any]:
    """Simulate ``plan``: predicted metrics beside the recorded ones (see the module doc)."""
    from controller.sim.summary import summarize
    from sessions.repository import effective_parameters

    result = simulate_plan(plan)
    summary = summarize(result, str(plan.scenario.get("preset", "")))
    predicted = {
        "metrics": summary["metrics"],
        "per_joint": {
            j: summary["per_joint"][j] for j in plan.present if j in summary["per_joint"]
        },
        "robot_stiffness_mean_nm_per_rad": summary["robot_stiffness_mean_nm_per_rad"],
        "robot_stiffness_final_nm_per_rad": summary["robot_stiffness_final_nm_per_rad"],
    }
    recorded = plan.recorded["metrics"]
    change = {
        m: (None if recorded.get(m) is None else predicted["metrics"][m] - recorded[m])
        for m in METRICS
    }
    params = effective_parameters(plan.controller_kind, plan.controller_params)
    return {
        "session_id": plan.session_id,
        "controller": plan.controller_kind,
        "alpha": params.get("alpha"),
        "beta": params.get("beta"),
        "params": params,
        "steps": plan.steps,
        "metrics_last_steps": min(LAST_STEPS, plan.steps),
        "patient_impedance": {
            "source": "recorded per step",
            "values_filled": plan.filled,
        },
        "recorded": plan.recorded,
        "predicted": predicted,
        "change": change,
        "series": {
            "recorded": {
                j: plan.recorded_series[j] for j in plan.active if j in plan.recorded_series
            },
            "predicted": _per_step(result, plan.active),
        },
        "wall_time_s": result.wall_time_s,
    }


def plot_replay(replay: Mapping[str, Any], path: str) -> None:
    """Per step, recorded and predicted E_RMS and robot stiffness of each actuated joint."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    predicted = replay["series"]["predicted"]
    recorded = replay["series"]["recorded"]
    joints = list(predicted)
    fig = Figure(figsize=(9.0, 3.2 * max(1, len(joints))))
    axes = np.atleast_2d(fig.subplots(max(1, len(joints)), 2, squeeze=False))
    for row, joint in enumerate(joints):
        for col, (key, label) in enumerate(
            (("e_rms_deg", "E_RMS (deg)"), ("robot_stiffness_nm_per_rad", "K_robot (N·m/rad)"))
        ):
            ax = axes[row, col]
            rec = [np.nan if v is None else v for v in recorded.get(joint, {}).get(key, [])]
            ax.plot(range(len(rec)), rec, "o-", label="recorded")
            ax.plot(range(len(predicted[joint][key])), predicted[joint][key], "s--", label="replay")
            ax.set_xlabel("step")
            ax.set_ylabel(label)
            ax.set_title(f"{joint}")
            ax.grid(True, alpha=0.3)
            ax.legend()
    fig.suptitle(
        f"session {replay['session_id']}: recorded ({replay['recorded']['controller']}) "
        f"vs replay ({replay['controller']}, α = {replay['alpha']}, β = {replay['beta']})"
    )
    fig.tight_layout()
    fig.savefig(path)
