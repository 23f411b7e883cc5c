"""Cohort studies (``exotutor study run``): grid files, rows, executors, the results folder.

The normal suite compares the 16-run example grid row for row on the local executor and on a
Dask ``LocalCluster`` (loopback); ``make study-check`` (marker ``study``) does the same for the
200-run sampled study.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from controller.sim.cohort import (
    GridError,
    expand,
    load_grid,
    parse_grid,
    read_csv,
    run_count,
    run_study,
    write_study,
)
from tests.paths import SCENARIOS

EXE = shutil.which("exotutor") or str(Path(sys.executable).with_name("exotutor"))
EXAMPLE = SCENARIOS / "grids" / "cohort-example.toml"
SAMPLE_200 = SCENARIOS / "grids" / "cohort-sample-200.toml"


def exotutor(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=timeout)


def test_the_example_grid_is_the_product_of_its_lists() -> None:
    grid = load_grid(EXAMPLE)
    runs = expand(grid)
    assert run_count(grid) == len(runs) == 16
    combos = {
        (r.values["seeds"], r.values["presets"], r.values["controllers"], r.values["beta"])
        for r in runs
    }
    assert len(combos) == 16
    assert [r.index for r in runs] == list(range(16))


def test_a_sample_is_drawn_the_same_way_every_time_within_its_ranges() -> None:
    grid = load_grid(SAMPLE_200)
    a, b = expand(grid), expand(load_grid(SAMPLE_200))
    assert len(a) == 200 and [r.values for r in a] == [r.values for r in b]
    speeds = [r.values["speed_kmh"] for r in a]
    assert 1.5 <= min(speeds) < max(speeds) <= 3.5 and len(set(speeds)) == 100
    assert all(isinstance(r.values["seeds"], int) for r in a)
    other = parse_grid({"sample": {"n": 5, "random_seed": 1, "speed_kmh": [1.5, 3.5]}})
    again = parse_grid({"sample": {"n": 5, "random_seed": 2, "speed_kmh": [1.5, 3.5]}})
    assert [r.values for r in expand(other)] != [r.values for r in expand(again)]


@pytest.mark.parametrize(
    ("doc", "names"),
    [
        ({"presetz": ["mild"]}, "presetz: unknown key; allowed:"),
        ({"beta": ["big"]}, "beta[0] = 'big': each value must be a number"),
        ({"seeds": []}, "seeds = []"),
        ({"steps": 0}, "steps = 0: allowed range is 1-100000"),
        ({"sample": {"n": 3, "speed_kmh": [3.0, 1.0]}}, "sample.speed_kmh = [3.0, 1.0]"),
        ({"sample": {"n": 0, "speed_kmh": [1.0, 3.0]}}, "sample.n = 0: allowed range is 1-"),
        ({"sample": {"n": 2, "presets": [1, 2]}}, "sample.presets: not a numeric axis"),
        ({"beta": [1.0], "sample": {"n": 2, "beta": [1, 2]}}, "sample.beta: beta is already"),
    ],
)
def test_a_bad_grid_names_the_key(doc: dict[str, Any], names: str) -> None:
    with pytest.raises(GridError) as err:
        parse_grid(doc)
    assert names in str(err.value)


def test_a_run_the_core_refuses_stops_the_study_before_anything_runs() -> None:
    grid = parse_grid({"steps": 2, "speed_kmh": [1.9, 9.0]})
    with pytest.raises(GridError, match=r"run 1 \(speed_kmh = 9.0\): .*speed"):
        run_study(grid)


def test_the_cli_refuses_a_bad_grid_with_status_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('controllers = ["fixed", "pid"]\nsteps = 2\n')
    proc = exotutor("study", "run", str(bad), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert "controller.kind = 'pid': allowed values are" in proc.stderr
    proc = exotutor("study", "run", str(EXAMPLE), "--executor", "spark")
    assert proc.returncode == 2 and "--executor 'spark': allowed values are local, dask" in (
        proc.stderr
    )
    assert not (tmp_path / "out").exists()


def test_a_row_carries_the_parameters_then_what_simulate_json_gives() -> None:
    grid = parse_grid(
        {"steps": 6, "seeds": [1], "presets": ["mild"], "controllers": ["mpc"], "beta": [0.5]}
    )
    (row,) = run_study(grid)
    assert list(row)[:6] == ["run", "seed", "preset", "controller", "beta", "error"]
    proc = exotutor(
        "simulate",
        "--json",
        "--steps",
        "6",
        "--seed",
        "1",
        "--preset",
        "mild",
        "--controller",
        "mpc",
        "--beta",
        "0.5",
    )
    assert proc.returncode == 0, proc.stderr
    sim = json.loads(proc.stdout)
    for key in ("e_rms_deg", "tau_user_rms_nm", "tau_robot_rms_nm"):
        assert row[f"metrics.{key}"] == sim["metrics"][key]
    assert (
        row["robot_stiffness_mean_nm_per_rad.knee"]
        == (sim["robot_stiffness_mean_nm_per_rad"]["knee"])
    )
    assert (
        row["patient_stiffness_mean_nm_per_rad.knee[1]"]
        == (sim["patient_stiffness_mean_nm_per_rad"]["knee"][1])
    )
    assert "wall_time_s" not in row  # differs between two runs of the same parameters


def test_weights_reach_only_the_controllers_that_take_them() -> None:
    grid = parse_grid({"steps": 2, "controllers": ["fixed", "mpc"], "beta": [0.5, 2.0]})
    rows = run_study(grid)
    fixed = [r for r in rows if r["controller"] == "fixed"]
    mpc = [r for r in rows if r["controller"] == "mpc"]
    assert [r["beta"] for r in fixed] == [None, None]
    assert [r["beta"] for r in mpc] == [0.5, 2.0]
    assert fixed[0]["metrics.e_rms_deg"] == fixed[1]["metrics.e_rms_deg"]
    assert mpc[0]["metrics.tau_robot_rms_nm"] != mpc[1]["metrics.tau_robot_rms_nm"]


def _compare(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x == y, f"run {x['run']} differs"


def test_the_example_grid_gives_the_same_rows_locally_and_on_a_dask_local_cluster(
    tmp_path: Path,
) -> None:
    grid = load_grid(EXAMPLE)
    local = run_study(grid, executor="local", workers=1)
    done: list[int] = []
    dask = run_study(grid, executor="dask", workers=2, progress=lambda n, _t: done.append(n))
    assert done == list(range(1, 17))
    _compare(local, dask)
    assert all(r["error"] == "" for r in local)
    # and the same files: CSV row for row, Parquet value for value
    a, b = write_study(local, tmp_path / "local"), write_study(dask, tmp_path / "dask")
    assert a.csv.read_bytes() == b.csv.read_bytes()
    import pyarrow.parquet as pq

    assert a.parquet is not None and b.parquet is not None
    table = pq.read_table(a.parquet)
    assert table.num_rows == 16 and table.equals(pq.read_table(b.parquet))
    assert table.column("metrics.e_rms_deg").to_pylist() == [r["metrics.e_rms_deg"] for r in local]
    csv_rows = read_csv(a.csv)
    assert [float(r["metrics.e_rms_deg"]) for r in csv_rows] == [
        r["metrics.e_rms_deg"] for r in local
    ]
    assert a.pdf.read_bytes().startswith(b"%PDF")


def test_the_command_writes_results_and_summary(tmp_path: Path) -> None:
    grid = tmp_path / "tiny.toml"
    grid.write_text('steps = 2\nseeds = [1, 2]\ncontrollers = ["mpc"]\n')
    out = tmp_path / "out"
    proc = exotutor(
        "study", "run", str(grid), "--executor", "dask", "--workers", "2", "--out", str(out)
    )
    assert proc.returncode == 0, proc.stderr
    assert "2 runs (0 failed)" in proc.stderr and "on dask (2 workers)" in proc.stderr
    assert {p.name for p in out.iterdir()} == {"results.csv", "results.parquet", "summary.pdf"}
    rows = read_csv(out / "results.csv")
    assert [r["seed"] for r in rows] == ["1", "2"]
    mine = run_study(parse_grid({"steps": 2, "seeds": [1, 2], "controllers": ["mpc"]}))
    assert [float(r["metrics.e_rms_deg"]) for r in rows] == [r["metrics.e_rms_deg"] for r in mine]
    from pypdf import PdfReader

    assert len(PdfReader(out / "summary.pdf").pages) == 2


@pytest.mark.study
def test_the_200_run_sample_gives_the_same_table_locally_and_on_dask(tmp_path: Path) -> None:
    """``make study-check``: the issue's 200-run comparison, with timings on stderr."""
    grid = load_grid(SAMPLE_200)
    t0 = time.perf_counter()
    local = run_study(grid, executor="local", workers=2)
    t1 = time.perf_counter()
    dask = run_study(grid, executor="dask", workers=2)
    t2 = time.perf_counter()
    _compare(local, dask)
    a, b = write_study(local, tmp_path / "local"), write_study(dask, tmp_path / "dask")
    assert a.csv.read_bytes() == b.csv.read_bytes()
    failed = sum(1 for r in local if r["error"])
    print(
        f"\n200-run study: local (2 processes) {t1 - t0:.1f} s, dask LocalCluster "
        f"(2 workers) {t2 - t1:.1f} s; {failed} failed runs; identical rows: yes",
        file=sys.stderr,
    )
    assert len(local) == 200
    assert all(math.isfinite(r["metrics.e_rms_deg"]) for r in local if not r["error"])


def test_the_property_grid_runs_on_the_same_engine_locally_and_on_dask() -> None:
    from controller.sim.properties import LAST_STEPS, grid_points, run_grid

    points = grid_points(
        {
            "speed_kmh": (1.9,),
            "damping_nms_per_rad": (2.0,),
            "preset": ("moderate",),
            "participation": ("active",),
            "seed": (1,),
            "exoskeleton": ("knee",),
        }
    )
    local = run_grid(points, steps=LAST_STEPS, workers=1)
    dask = run_grid(points, steps=LAST_STEPS, workers=1, executor="dask")
    assert local and local == dask


def test_the_summary_keeps_apart_what_it_would_pool_and_counts_a_run_once(tmp_path: Path) -> None:
    """fixed under two β is one run, not two; active and passive, and each β of the MPC, are
    separate lines of the table; K_robot has its unit; the plots' legends name the presets,
    the participation and each β (read back from the PDF's text)."""
    from pypdf import PdfReader

    from controller.sim.cohort import AXES
    from controller.sim.study_summary import distinct_runs, group_key

    doc = {
        "steps": 2,
        "seeds": [1],
        "presets": ["mild", "severe"],
        "participation": ["active", "passive"],
        "controllers": ["fixed", "mpc"],
        "beta": [0.5, 2.0],
    }
    rows = run_study(parse_grid(doc))
    assert len(rows) == 16
    runs, duplicates = distinct_runs(rows, [a.column for a in AXES])
    assert (len(runs), duplicates) == (12, 4)  # fixed × 2 presets × 2 participations: once
    groups = {group_key(r) for r in runs}
    assert len(groups) == 12
    assert {g[1] for g in groups} == {"active", "passive"}
    assert {g[3] for g in groups if g[0] == "mpc"} == {"0.5", "2"}
    files = write_study(rows, tmp_path)
    pages = [p.extract_text() for p in PdfReader(files.pdf).pages]
    assert len(pages) == 2
    assert "12 distinct runs (4 duplicate rows counted once)" in pages[0]
    assert "preset mild" in pages[0] and "preset severe" in pages[0]
    assert "passive (hollow)" in pages[0] and "β 0.5" in pages[0] and "β 2" in pages[0]
    table = pages[1]
    assert "K_robot (N·m/rad)" in table and "participation" in table
    assert table.count("fixed support [fixed]") == 4  # 2 presets × 2 participations
    assert table.count("assist-as-needed (MPC) [mpc]") == 8  # × 2 β
