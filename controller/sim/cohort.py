"""Cohort studies: one grid file, many simulated patients and controllers, one row per run.

A grid file (TOML) names lists of values; the study runs their product, one run each::

    steps = 6
    seeds = [1, 2]
    presets = ["mild", "severe"]
    controllers = ["fixed", "mpc"]
    alpha = [15000.0]
    beta = [0.5, 2.0]          # 2 × 2 × 2 × 1 × 2 = 16 runs

A ``[sample]`` table adds ``n`` random points, drawn uniformly over ``[low, high]`` ranges of
the numeric axes (``random_seed`` seeds the draw), each combined with every combination of
the lists. A ``[scenario]`` table holds scenario-file tables every run starts from (the same
keys as ``scenarios/*.toml``); the axes override it.

Every run is a pure function of its parameters (each scenario is seeded), so the rows are the
same whichever executor ran them and in whatever order the runs finished: rows are sorted by
run index. A row is the run's parameters, then the flattened JSON object of
``exotutor simulate --json`` (:func:`controller.sim.summary.summarize`) without its wall
time. Whatever that object holds, the row carries; nothing here names a metric except the
summary plots.

A controller parameter (``alpha``, ``beta``, ``damping`` ...) is passed only to the kinds that
take it (``fixed`` has no weights): its cell is then empty, so two such rows are visibly the
same run. The executors: ``local`` (this machine: in-process for one worker, else a process
pool) and ``dask`` (Dask distributed: a ``LocalCluster`` on loopback, or the scheduler at
``scheduler``, whose workers must have exotutor installed).
"""

from __future__ import annotations

import csv
import itertools
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from controller.errors import ConfigError, ExotutorError

EXECUTORS = ("local", "dask")
MAX_RUNS = 100_000


class GridError(ConfigError):
    """A grid file that is malformed or out of range (the message names the key)."""


@dataclass(frozen=True, slots=True)
class Axis:
    """One parameter a grid may vary: its list key, its column and where it goes."""

    key: str  # the grid file's key (a list), also the [sample] key (a range)
    column: str  # the results' column
    path: tuple[str, ...]  # where the value goes in a scenario document
    kind: type  # str, int or float
    controller_param: bool = False  # passed only to controller kinds that take it


AXES: tuple[Axis, ...] = (
    Axis("seeds", "seed", ("seed",), int),
    Axis("presets", "preset", ("preset",), str),
    Axis("exoskeletons", "exoskeleton", ("exoskeleton", "configuration"), str),
    Axis("participation", "participation", ("patient", "participation"), str),
    Axis("controllers", "controller", ("controller", "kind"), str),
    Axis("speed_kmh", "speed_kmh", ("gait", "speed_kmh"), float),
    Axis("alpha", "alpha", ("controller", "alpha"), float, True),
    Axis("beta", "beta", ("controller", "beta"), float, True),
    Axis("stiffness", "stiffness_nm_per_rad", ("controller", "stiffness_nm_per_rad"), float, True),
    Axis(
        "stiffness_max",
        "stiffness_max_nm_per_rad",
        ("controller", "stiffness_max_nm_per_rad"),
        float,
        True,
    ),
    Axis("damping", "damping_nms_per_rad", ("controller", "damping_nms_per_rad"), float, True),
    *(
        Axis(
            f"patient_{joint}_stiffness",
            f"patient_{joint}_stiffness_nm_per_rad",
            ("patient", joint, "stiffness_nm_per_rad"),
            float,
        )
        for joint in ("hip", "knee", "ankle")
    ),
    *(
        Axis(
            f"patient_{joint}_damping",
            f"patient_{joint}_damping_nms_per_rad",
            ("patient", joint, "damping_nms_per_rad"),
            float,
        )
        for joint in ("hip", "knee", "ankle")
    ),
    Axis("angle_noise_std_deg", "angle_noise_std_deg", ("sensors", "angle_noise_std_deg"), float),
)
"""Every axis, in the order its column appears in the results."""

AXIS_BY_KEY = {a.key: a for a in AXES}
TOP_KEYS = ("steps", "scenario", "sample")
SAMPLE_KEYS = ("n", "random_seed")
LEFT_OUT = ("wall_time_s",)
"""Summary keys a row leaves out: they differ between two runs of the same parameters."""


@dataclass(frozen=True, slots=True)
class Grid:
    """A parsed grid file: the base scenario, the lists, and the random sample."""

    steps: int | None = None
    scenario: Mapping[str, Any] = field(default_factory=dict)
    lists: Mapping[str, Sequence[Any]] = field(default_factory=dict)
    sample_n: int = 0
    sample_ranges: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    random_seed: int = 0

    @property
    def axes(self) -> list[Axis]:
        """The axes this grid varies, in column order."""
        used = set(self.lists) | set(self.sample_ranges)
        return [a for a in AXES if a.key in used]


@dataclass(frozen=True, slots=True)
class Run:
    """One run: its index and the value of each axis the grid varies (by axis key)."""

    index: int
    values: Mapping[str, Any]


def _type_name(kind: type) -> str:
    return {str: "a string", int: "an integer", float: "a number"}[kind]


def _check_value(axis: Axis, value: Any, where: str) -> Any:
    if axis.kind is float and isinstance(value, int | float) and not isinstance(value, bool):
        if not math.isfinite(float(value)):
            raise GridError(f"{where} = {value!r}: must be finite")
        return float(value)
    if axis.kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if axis.kind is str and isinstance(value, str):
        return value
    raise GridError(f"{where} = {value!r}: each value must be {_type_name(axis.kind)}")


def parse_grid(doc: Mapping[str, Any]) -> Grid:
    """A grid from a parsed TOML document.

    Raises:
        GridError: an unknown key, a value of the wrong type, an empty list, a bad range, or
            more than 100000 runs (each message names the key and what is allowed).
    """
    allowed = ", ".join([*TOP_KEYS, *AXIS_BY_KEY])
    lists: dict[str, list[Any]] = {}
    for key, value in doc.items():
        if key in TOP_KEYS:
            continue
        axis = AXIS_BY_KEY.get(key)
        if axis is None:
            raise GridError(f"{key}: unknown key; allowed: {allowed}")
        values = value if isinstance(value, list) else [value]
        if not values:
            raise GridError(f"{key} = []: give at least one value")
        lists[key] = [_check_value(axis, v, f"{key}[{i}]") for i, v in enumerate(values)]
    steps = doc.get("steps")
    if steps is not None and (
        not isinstance(steps, int) or isinstance(steps, bool) or not 1 <= steps <= 100_000
    ):
        raise GridError(f"steps = {steps!r}: allowed range is 1-100000")
    scenario = doc.get("scenario", {})
    if not isinstance(scenario, Mapping):
        raise GridError("scenario: must be a table of scenario-file tables")
    sample = doc.get("sample", {})
    if not isinstance(sample, Mapping):
        raise GridError("sample: must be a table (n, random_seed, and [low, high] ranges)")
    ranges: dict[str, tuple[float, float]] = {}
    n = sample.get("n", 0 if not sample else None)
    random_seed = sample.get("random_seed", 0)
    for key, value in sample.items():
        if key in SAMPLE_KEYS:
            continue
        axis = AXIS_BY_KEY.get(key)
        numeric = [a.key for a in AXES if a.kind is not str]
        if axis is None or axis.kind is str:
            raise GridError(
                f"sample.{key}: not a numeric axis; allowed: {', '.join([*SAMPLE_KEYS, *numeric])}"
            )
        if key in lists:
            raise GridError(f"sample.{key}: {key} is already a list of the grid; give one or other")
        if (
            not isinstance(value, list)
            or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
            or not all(math.isfinite(v) for v in value)
            or value[0] > value[1]
        ):
            raise GridError(f"sample.{key} = {value!r}: give a range [low, high] with low <= high")
        if axis.kind is int and not all(isinstance(v, int) for v in value):
            raise GridError(f"sample.{key} = {value!r}: the bounds must be integers")
        ranges[key] = (value[0], value[1])
    if sample:
        if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_RUNS:
            raise GridError(f"sample.n = {n!r}: allowed range is 1-{MAX_RUNS}")
        if not ranges:
            raise GridError("sample: give at least one range, e.g. speed_kmh = [1.5, 3.5]")
        if not isinstance(random_seed, int) or isinstance(random_seed, bool) or random_seed < 0:
            raise GridError(f"sample.random_seed = {random_seed!r}: a non-negative integer")
    grid = Grid(steps, dict(scenario), lists, int(n or 0), ranges, int(random_seed))
    total = run_count(grid)
    if total > MAX_RUNS:
        raise GridError(f"the grid has {total} runs: at most {MAX_RUNS}")
    return grid


def load_grid(path: str | Path) -> Grid:
    """Read and parse a grid file.

    Raises:
        GridError: a missing file, bad TOML, or a bad grid (see :func:`parse_grid`).
    """
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GridError(f"grid file {p} does not exist") from None
    except tomllib.TOMLDecodeError as err:
        raise GridError(f"grid file {p} is not valid TOML: {err}") from None
    return parse_grid(doc)


def run_count(grid: Grid) -> int:
    """How many runs the grid makes."""
    product = math.prod(len(v) for v in grid.lists.values())
    return product * (grid.sample_n if grid.sample_ranges else 1)


def expand(grid: Grid) -> list[Run]:
    """Every run of the grid, in a fixed order (lists in axis order, sample point outermost).

    The sample is drawn once with ``numpy.random.default_rng(random_seed)``, the ranges in
    axis order, so the same file always gives the same runs.
    """
    list_axes = [a for a in AXES if a.key in grid.lists]
    combos = list(itertools.product(*(grid.lists[a.key] for a in list_axes)))
    points: list[dict[str, Any]] = [{}]
    if grid.sample_ranges:
        rng = np.random.default_rng(grid.random_seed)
        draws: dict[str, Any] = {}
        for axis in (a for a in AXES if a.key in grid.sample_ranges):
            low, high = grid.sample_ranges[axis.key]
            if axis.kind is int:
                draws[axis.key] = rng.integers(
                    int(low), int(high), size=grid.sample_n, endpoint=True
                )
            else:
                draws[axis.key] = rng.uniform(low, high, size=grid.sample_n)
        points = [
            {key: axis_value(key, values[i]) for key, values in draws.items()}
            for i in range(grid.sample_n)
        ]
    runs: list[Run] = []
    for point in points:
        for combo in combos:
            values = dict(zip((a.key for a in list_axes), combo, strict=True))
            values.update(point)
            runs.append(Run(len(runs), values))
    return runs


def axis_value(key: str, value: Any) -> Any:
    """A drawn numpy value as the plain Python value of its axis."""
    return int(value) if AXIS_BY_KEY[key].kind is int else float(value)


def _accepted_params(kind: str) -> set[str] | None:
    from controller.control.base import CONTROLLER_KINDS

    accepted = CONTROLLER_KINDS.accepted(CONTROLLER_KINDS.resolve(kind))
    return None if accepted is None else set(accepted)


def _controller_kind(grid: Grid, values: Mapping[str, Any]) -> str:
    if "controllers" in values:
        return str(values["controllers"])
    controller = grid.scenario.get("controller", {})
    return str(controller.get("kind", "fixed")) if isinstance(controller, Mapping) else "fixed"


def applied_values(grid: Grid, run: Run) -> dict[str, Any]:
    """The run's axis values that reach the scenario: controller parameters only for a kind
    that takes them (by its constructor's signature)."""
    accepted = _accepted_params(_controller_kind(grid, run.values))
    out = {}
    for key, value in run.values.items():
        axis = AXIS_BY_KEY[key]
        if axis.controller_param and accepted is not None and axis.path[-1] not in accepted:
            continue
        out[key] = value
    return out


def scenario_document(grid: Grid, run: Run) -> dict[str, Any]:
    """The scenario tables of one run: the grid's ``[scenario]`` with the run's values over it."""
    from controller.sim.scenario import apply_overrides

    overrides: dict[str, Any] = {}
    if grid.steps is not None:
        overrides["steps"] = grid.steps
    for key, value in applied_values(grid, run).items():
        *parents, leaf = AXIS_BY_KEY[key].path
        node = overrides
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return apply_overrides(dict(grid.scenario), overrides)


def check_runs(grid: Grid, runs: Iterable[Run]) -> None:
    """Validate every run's scenario before any is simulated (a bad value fails the study at
    once, not after an hour).

    Raises:
        GridError: the first run whose scenario the core refuses, with the run's values.
    """
    from controller.sim.scenario import ScenarioError, build_scenario

    seen: set[str] = set()
    for run in runs:
        doc = scenario_document(grid, run)
        key = repr(sorted(doc.items(), key=lambda kv: kv[0]))
        if key in seen:
            continue
        seen.add(key)
        try:
            build_scenario(doc)
        except ScenarioError as err:
            raise GridError(f"run {run.index} ({_describe(run)}): {err}") from None


def _describe(run: Run) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in run.values.items())


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """A nested JSON object as one level of columns: ``a.b`` for tables, ``a[0]`` for lists."""
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(value, list | tuple):
        out = {}
        for i, v in enumerate(value):
            out.update(flatten(v, f"{prefix}[{i}]"))
        return out
    return {prefix: value}


Task = tuple[int, dict[str, Any], dict[str, Any]]
"""What a worker gets: run index, the columns of the run's parameters, the scenario document."""


def tasks(grid: Grid, runs: Sequence[Run]) -> list[Task]:
    """The picklable work items of the runs (plain dicts: they travel to other machines)."""
    out = []
    for run in runs:
        applied = applied_values(grid, run)
        params = {
            a.column: applied.get(a.key) for a in grid.axes
        }  # None: not passed to this controller
        out.append((run.index, params, scenario_document(grid, run)))
    return out


def run_task(task: Task) -> dict[str, Any]:
    """Simulate one run and return its row (a module-level function: workers import it).

    A run the simulator refuses mid-way (e.g. a controller's non-finite torque) gives a row
    with ``error`` set and no metrics, so one bad corner does not lose the whole study.
    """
    from controller.sim.scenario import build_scenario
    from controller.sim.simulator import Simulator
    from controller.sim.summary import summarize

    index, params, doc = task
    row: dict[str, Any] = {"run": index, **params}
    try:
        sc = build_scenario(doc)
        result = Simulator(sc.setup, sc.make_controller()).run(sc.steps)
        summary = summarize(result, sc.preset)
    except ExotutorError as err:
        row["error"] = str(err)
        return row
    for key in LEFT_OUT:
        summary.pop(key, None)
    row["error"] = ""
    for key, value in flatten(summary).items():
        row.setdefault(key, value)  # a parameter column keeps its place and its value
    return row


ProgressCallback = Callable[[int, int], None]
W = TypeVar("W")
R = TypeVar("R")


def run_study(
    grid: Grid,
    *,
    executor: str = "local",
    workers: int = 1,
    scheduler: str | None = None,
    processes: bool = True,
    progress: ProgressCallback | None = None,
) -> list[dict[str, Any]]:
    """Every run of ``grid``, one row each, sorted by run index.

    Args:
        executor: ``local`` or ``dask``.
        workers: worker processes (local) or LocalCluster workers (dask without a scheduler).
        scheduler: a Dask scheduler's address (``tcp://host:8786``); None: a LocalCluster.
        processes: dask LocalCluster workers as processes (True) or threads of this process.
        progress: called with (runs done, runs in all) as runs finish.

    Raises:
        GridError: a bad executor or worker count, or a run whose scenario is refused.
    """
    if executor not in EXECUTORS:  # before the runs are expanded and checked
        raise GridError(f"--executor {executor!r}: allowed values are {', '.join(EXECUTORS)}")
    runs = expand(grid)
    check_runs(grid, runs)
    rows = map_work(
        run_task,
        tasks(grid, runs),
        executor=executor,
        workers=workers,
        scheduler=scheduler,
        processes=processes,
        progress=progress,
    )
    return sorted(rows, key=lambda r: int(r["run"]))


def map_work(
    function: Callable[[W], R],
    work: Sequence[W],
    *,
    executor: str = "local",
    workers: int = 1,
    scheduler: str | None = None,
    processes: bool = True,
    progress: ProgressCallback | None = None,
) -> list[R]:
    """``function`` over ``work`` on an executor, the results in the order of ``work``.

    The one engine of every study: ``local`` is a pool of spawned processes (or this
    process for one worker); ``dask`` is Dask distributed, a ``LocalCluster`` on loopback or
    the scheduler at ``scheduler``. ``function`` must be importable by the workers (module
    level) and each item picklable.

    Raises:
        GridError: a bad executor or worker count, or Dask missing or unreachable.
    """
    if executor not in EXECUTORS:
        raise GridError(f"--executor {executor!r}: allowed values are {', '.join(EXECUTORS)}")
    if not 1 <= workers <= 1024:
        raise GridError(f"--workers {workers}: allowed range is 1-1024")
    if scheduler is not None and executor != "dask":
        raise GridError("--scheduler: only with --executor dask")
    if executor == "dask":
        return _map_dask(function, work, workers, scheduler, processes, progress)
    return _map_local(function, work, workers, progress)


def _map_local(
    function: Callable[[W], R],
    work: Sequence[W],
    workers: int,
    progress: ProgressCallback | None,
) -> list[R]:
    results: dict[int, R] = {}
    if workers == 1 or len(work) <= 1:
        for i, item in enumerate(work):
            results[i] = function(item)
            if progress is not None:
                progress(len(results), len(work))
        return [results[i] for i in range(len(work))]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn: a clean interpreter per worker (no forked threads or numba state)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(function, item): i for i, item in enumerate(work)}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            if progress is not None:
                progress(len(results), len(work))
    return [results[i] for i in range(len(work))]


def _map_dask(
    function: Callable[[W], R],
    work: Sequence[W],
    workers: int,
    scheduler: str | None,
    processes: bool,
    progress: ProgressCallback | None,
) -> list[R]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise GridError(
            "--executor dask needs Dask distributed: pip install 'exotutor[research]'"
        ) from None
    results: dict[int, R] = {}
    cluster = None
    try:
        if scheduler is None:
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=processes,
                host="127.0.0.1",
                dashboard_address=None,
            )
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout=30)
            except OSError as err:
                raise GridError(f"--scheduler {scheduler}: cannot connect ({err})") from None
        with client:
            futures = client.map(function, list(work), pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in as_completed(futures):
                results[index[future.key]] = future.result()
                if progress is not None:
                    progress(len(results), len(work))
    finally:
        if cluster is not None:
            cluster.close()
    return [results[i] for i in range(len(work))]


# -- results --------------------------------------------------------------------------------


def columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Every column of the rows, in the order they first appear."""
    out: dict[str, None] = {}
    for row in rows:
        for key in row:
            out.setdefault(key, None)
    return list(out)


def write_csv(rows: Sequence[Mapping[str, Any]], path: str | Path) -> None:
    """``results.csv``: floats as ``repr`` (they read back bit for bit), empty for none."""
    cols = columns(rows)
    with Path(path).open("w", newline="", encoding="utf-8") as out:
        writer = csv.writer(out)
        writer.writerow(cols)
        for row in rows:
            writer.writerow(["" if row.get(c) is None else _cell(row.get(c)) for c in cols])


def _cell(value: Any) -> Any:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return value


def write_parquet(rows: Sequence[Mapping[str, Any]], path: str | Path) -> bool:
    """``results.parquet`` (pyarrow); False when pyarrow is not installed."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    cols = columns(rows)
    table = pa.table({c: pa.array([row.get(c) for row in rows]) for c in cols})
    pq.write_table(table, str(path))
    return True


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``results.csv`` as strings (for comparisons and tests)."""
    with Path(path).open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def write_summary_pdf(rows: Sequence[Mapping[str, Any]], path: str | Path) -> int:
    """``summary.pdf`` (:mod:`controller.sim.study_summary`): distinct runs, grouped by
    controller, participation, weights and preset. Returns the page count."""
    from controller.sim.study_summary import write_summary_pdf as write

    return write(rows, path, [a.column for a in AXES])


@dataclass(frozen=True, slots=True)
class StudyFiles:
    """What :func:`write_study` wrote."""

    csv: Path
    parquet: Path | None
    pdf: Path


def write_study(rows: Sequence[Mapping[str, Any]], out_dir: str | Path) -> StudyFiles:
    """``results.csv``, ``results.parquet`` (with pyarrow) and ``summary.pdf`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "results.csv")
    parquet = out / "results.parquet"
    wrote = write_parquet(rows, parquet)
    write_summary_pdf(rows, out / "summary.pdf")
    return StudyFiles(out / "results.csv", parquet if wrote else None, out / "summary.pdf")
