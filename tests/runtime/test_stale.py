"""The staleness limit as a duration: the scenario key, the older tick count, the installation."""

from __future__ import annotations

import pytest

from backend.limits import InstallationLimits
from backend.settings import Settings
from controller.errors import ConfigError
from controller.runtime.safety import STALE_MS, SafetyLimits, stale_limit_s
from controller.sim.scenario import ScenarioError, build_scenario


def test_the_scenario_key_is_milliseconds_and_the_older_tick_count_converts_at_its_rate() -> None:
    assert build_scenario({}).stale_ms is None  # the installation's
    assert build_scenario({"safety": {"stale_ms": 30}}).stale_ms == 30.0
    old = build_scenario({"safety": {"stale_ticks": 3}, "simulation": {"control_rate_hz": 200}})
    assert old.stale_ms == pytest.approx(17.5)  # stops at the 4th tick at 200 Hz, as before
    with pytest.raises(ScenarioError, match="stale_ms"):
        build_scenario({"safety": {"stale_ms": 0.1}})
    with pytest.raises(ScenarioError, match="not both"):
        build_scenario({"safety": {"stale_ms": 30, "stale_ticks": 3}})


def test_the_supervisor_converts_the_older_tick_count_with_its_period() -> None:
    assert stale_limit_s(SafetyLimits(), 0.001) == STALE_MS / 1e3 == 0.05
    assert stale_limit_s(SafetyLimits(stale_ticks=3), 0.005) == pytest.approx(0.0175)
    with pytest.raises(ConfigError, match=r"safety\.stale_ms"):
        SafetyLimits(stale_ms=0.0)


def test_a_session_may_lower_the_installations_staleness_limit_never_raise_it() -> None:
    limits = InstallationLimits.from_settings(Settings(stale_ms=40.0))
    assert limits.safety_limits(60.0).stale_ms == 40.0
    assert limits.safety_limits(60.0, stale_ms=20.0).stale_ms == 20.0
    assert limits.safety_limits(60.0, stale_ms=80.0).stale_ms == 40.0
    with pytest.raises(ConfigError, match=r"safety\.stale_ms = 80"):
        limits.check_scenario({"safety": {"stale_ms": 80}}, {"knee": True})
