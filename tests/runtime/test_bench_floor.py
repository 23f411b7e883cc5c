"""The loop benchmark's arithmetic against the floor: misses near changes, and the verdicts."""

from __future__ import annotations

import pytest

from benchmarks.loop_check import judge
from controller.bench.loop import _Change, _merge_floor, _near_changes, floor_loop


def test_misses_near_a_change_are_those_from_its_sending_to_100_ms_after_it_took_effect() -> None:
    # The status as sampled: misses rise at tick 105 and at tick 900.
    series = [(t, 0 if t < 105 else 1 if t < 900 else 2) for t in range(0, 1000, 2)]
    done = [_Change("weights", 100, 101, True), _Change("estimator", 500, 502, True)]
    out = _near_changes(done, series, 200.0, floor_misses=1, floor_ticks=1000)
    assert out["misses_near_changes"] == 1  # tick 105 is within 20 ticks of the first
    assert out["misses_near_changes_by_kind"]["weights"] == 1
    assert out["misses_near_changes_by_kind"]["estimator"] == 0
    assert out["changes"]["weights"] == 1 and out["changes_refused"] == 0
    assert out["ticks_near_changes"] == (121 - 100) + (522 - 500)
    assert out["floor_expected_near_changes"] == pytest.approx(out["ticks_near_changes"] / 1000)


def test_overlapping_windows_count_their_misses_once() -> None:
    series = [(t, 0 if t < 110 else 1) for t in range(0, 400, 2)]
    done = [_Change("weights", 100, 100, True), _Change("parameters", 105, 106, True)]
    out = _near_changes(done, series, 200.0, floor_misses=0, floor_ticks=1000)
    assert out["misses_near_changes"] == 1
    assert out["ticks_near_changes"] == 126 - 100


def test_the_floor_is_a_do_nothing_loop_with_the_same_pacer() -> None:
    parts = [floor_loop(1000.0, 50), floor_loop(1000.0, 50)]
    merged = _merge_floor(parts)
    assert merged["floor_ticks"] == 100 and merged["floor_misses"] >= 0
    assert 0.0 <= merged["floor_p50_us"] <= merged["floor_p99_us"] <= merged["floor_max_us"]


def test_a_run_passes_within_twice_the_floor_plus_its_share_and_only_if_it_ends_ok() -> None:
    run = {"misses": 10, "floor_misses": 3, "ticks": 4000, "safety_state": "ok"}
    assert judge(run, 0.001) == ("<= 10.0", "ok")
    assert judge({**run, "misses": 11}, 0.001)[1] == "FAIL"
    assert judge({**run, "safety_state": "stopped"}, 0.001)[1] == "FAIL"
    near = {**run, "misses_near_changes": 2, "floor_expected_near_changes": 1.2}
    assert judge(near, 0.0, changes=True)[1] == "ok"
    assert judge({**near, "misses_near_changes": 3}, 0.0, changes=True)[1] == "FAIL"
