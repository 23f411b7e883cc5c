"""Properties of the safety supervisor's output on random ticks of every exoskeleton: what
the limits promise, whatever the controller asks, the patient does or the sensors say."""

from __future__ import annotations

import numpy as np
import pytest

from controller.model.exoskeleton import CONFIGURATIONS, Exoskeleton
from controller.runtime.safety import SafetyLimits, SafetySupervisor
from controller.types import JointState

DT_S = 0.005


@pytest.mark.parametrize("configuration", sorted(CONFIGURATIONS))
@pytest.mark.parametrize("seed", [0, 1])
def test_the_output_keeps_every_limit(configuration: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    exo = Exoskeleton(modes=CONFIGURATIONS[configuration])
    limits = SafetyLimits(joint_torque_limit_nm={"knee": 20.0}) if seed else SafetyLimits()
    sup = SafetySupervisor(limits, exo, DT_S)
    cap = np.full(3, limits.torque_limit_nm)
    if seed:
        cap[1] = min(cap[1], 20.0)  # the installation's lower knee limit
    step = limits.torque_rate_limit_nm_per_s * DT_S
    q = np.array([0.3, -0.5, 0.05])
    previous = np.zeros(3)
    kinds: set[str] = set()
    for i in range(3000):
        drift = 0.004 if (i // 600) % 2 else -0.004  # out of the range one way, then the other
        q = q + drift + 0.02 * rng.standard_normal(3)
        if i % 600 == 0:
            q = np.array([0.3, -0.5, 0.05])
        state = None if i % 97 == 5 else JointState(i * DT_S, q.copy(), rng.standard_normal(3))
        asked = 40.0 * rng.standard_normal(3)
        stiffness = np.abs(150.0 * rng.standard_normal(3)) if i % 2 else None
        out = sup.check(i, i * DT_S, state, asked, stiffness)
        tau = out.command_nm
        kinds |= {e.kind for e in out.events}
        assert np.all(np.isfinite(tau))
        assert np.all(tau[~exo.active_mask] == 0.0), "torque on a joint without a motor"
        if sup.stopped:
            assert np.all(tau == 0.0) and out.state in ("stopped", "estop")
            sup.reset(i, i * DT_S)
            previous = np.zeros(3)
            continue
        assert np.all(np.abs(tau) <= cap + 1e-12), (i, tau)
        assert np.all(np.abs(tau) <= np.abs(asked) + 1e-12), "a limit added torque"
        assert np.all((tau == 0.0) | (np.sign(tau) == np.sign(asked))), "a limit turned it round"
        rising = np.abs(tau) - np.where(np.sign(tau) == np.sign(previous), np.abs(previous), 0.0)
        assert np.all(rising <= step + 1e-9), (i, tau, previous)
        previous = tau
    # the walk reached the limits: the properties were tested where they act
    assert {"torque_rate_limit", "rom_fade", "rom_warning"} <= kinds, kinds
