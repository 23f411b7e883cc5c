"""The plan's promises on any history: within the stated step of the last session, inside the
limits it is given (a limit wins over the step), the controller kept, noise held, and the
direction of support following the patient's gap."""

from __future__ import annotations

import numpy as np
import pytest

from sessions.planner import (
    BETA_FACTOR,
    CEILING_STEP_NM_PER_RAD,
    SPEED_STEP_KMH,
    PlanLimits,
    SessionRecord,
    propose,
)


def _record(
    i: int,
    k: tuple[float, float],
    beta: float = 1.0,
    ceiling: float = 150.0,
    e: float = 7.0,
    stops: int = 0,
    speed: float = 1.9,
) -> SessionRecord:
    return SessionRecord(
        session_id=i,
        controller_kind="mpc",
        params={"alpha": 1.5e4, "beta": beta, "stiffness_max_nm_per_rad": ceiling},
        speed_kmh=speed,
        duration_s=300.0,
        patient_stiffness_nm_per_rad=k,
        robot_stiffness_nm_per_rad=25.0,
        e_rms_deg=e,
        stops=stops,
    )


@pytest.mark.parametrize("seed", range(40))
def test_any_history_stays_within_the_step_and_the_limits(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    limits = PlanLimits(stiffness_max_nm_per_rad=float(rng.uniform(40, 200)))
    history = [
        _record(
            i,
            (float(rng.uniform(0, 160)), float(rng.uniform(0, 110))),
            beta=float(rng.uniform(0.1, 10)),
            ceiling=float(rng.uniform(10, 200)),
            e=float(rng.uniform(2, 12)),
            stops=int(rng.integers(0, 2)),
            speed=float(rng.uniform(0.5, 6)),
        )
        for i in range(n)
    ]
    plan = propose(history, "knee", limits).as_dict()["settings"]
    last = history[-1]
    assert plan["controller"]["value"] == "mpc"
    assert plan["alpha"]["value"] == 1.5e4
    beta = plan["beta"]["value"]
    assert limits.beta_range[0] <= beta <= limits.beta_range[1]
    assert (
        last.params["beta"] / BETA_FACTOR - 1e-9 <= beta <= last.params["beta"] * BETA_FACTOR + 1e-9
        or beta in limits.beta_range
    )
    ceiling = plan["stiffness_max_nm_per_rad"]["value"]
    assert ceiling <= limits.stiffness_max_nm_per_rad
    assert abs(
        ceiling - last.params["stiffness_max_nm_per_rad"]
    ) <= CEILING_STEP_NM_PER_RAD + 0.05 or ceiling in (5.0, limits.stiffness_max_nm_per_rad)
    speed = plan["speed_kmh"]["value"]
    assert abs(speed - last.speed_kmh) <= SPEED_STEP_KMH + 0.01 or speed in limits.speed_range_kmh
    if last.stops:
        assert speed <= last.speed_kmh
    for s in plan.values():
        assert s["reason"].endswith(".")


def test_support_follows_the_gap_and_noise_is_held() -> None:
    stronger = [_record(i, (100 + 8 * i, 60 + 8 * i)) for i in range(4)]
    weaker = [_record(i, (100 - 12 * i, 60 - 8 * i)) for i in range(4)]
    flat = [_record(i, (100 + d, 60 - d)) for i, d in enumerate((0, 2, -2, 1))]
    up, down, held = (propose(h).settings for h in (stronger, weaker, flat))
    assert up["beta"].value > 1.0 and up["stiffness_max_nm_per_rad"].value < 150.0
    assert down["beta"].value < 1.0
    assert held["beta"].value == 1.0 and held["stiffness_max_nm_per_rad"].value == 150.0
    assert "rose" in up["beta"].reason and "fell" in down["beta"].reason


def test_no_history_gives_the_defaults_said_so() -> None:
    plan = propose([])
    assert plan.based_on_session_id is None
    assert all("no earlier session" in p.reason for p in plan.settings.values())
