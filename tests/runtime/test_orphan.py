"""A spawned child whose parent is SIGKILLed while the child is still starting goes with it.

Each test runs a real parent process (a fresh interpreter) that spawns the child, prints its
pid and kills itself with SIGKILL; the child must be gone within a few seconds."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from controller.runtime.orphan import SPAWN
from tests.paths import REPO

GONE_WITHIN_S = 5.0

PARENT = """
import os, signal, sys
{setup}
with open(sys.argv[1], "w") as out:
    out.write(" ".join(map(str, pids)))
os.kill(os.getpid(), signal.SIGKILL)
"""

SLOW_START = """
from controller.runtime.orphan import SPAWN
from tests.runtime.slow_start import target
os.environ["EXOTUTOR_TEST_SLOW_START"] = "1"  # the child's import of it takes a minute
process = SPAWN.Process(target=target, daemon=True)
process.start()
pids = [process.pid]
"""

POOL_WORKER = """
import time
from concurrent.futures import ProcessPoolExecutor
from controller.runtime.orphan import SPAWN
pool = ProcessPoolExecutor(1, mp_context=SPAWN)
pool.submit(time.sleep, 0.0).result()  # started, and now waiting on its call queue
pids = list(pool._processes)
"""

STANDBY = """
from controller.runtime.loop_process import StandbyLoop
standby = StandbyLoop()
pids = [standby.process.pid]
"""

REPORT_WORKERS = """
import time
from sessions.report_cache import _workers
pool = _workers()
pool.submit(time.sleep, 0.0)
pids = list(pool._processes)
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"  # a zombie has exited (its new parent has not reaped it yet)


def _children_after_parent_sigkill(setup: str, tmp: Path) -> list[int]:
    """Run a parent that spawns with ``setup`` and SIGKILLs itself at once; the children left
    alive ``GONE_WITHIN_S`` later. (Their pids come back in a file: a child left behind would
    hold a stdout pipe open.)"""
    pids_file, err = tmp / "pids", tmp / "stderr"
    with err.open("wb") as stderr:
        parent = subprocess.run(
            [sys.executable, "-c", PARENT.format(setup=setup), str(pids_file)],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            timeout=60,
        )
    assert parent.returncode == -9, err.read_text()
    pids = [int(p) for p in pids_file.read_text().split()]
    assert pids, err.read_text()
    deadline = time.monotonic() + GONE_WITHIN_S
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = [p for p in pids if _alive(p)]
    for pid in left:  # do not leave them to the next test
        os.kill(pid, 9)
    return left


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_a_child_killed_mid_import_goes_with_its_parent(tmp_path: Path) -> None:
    # the child is importing its target's module (a minute long) when its parent dies
    assert _children_after_parent_sigkill(SLOW_START, tmp_path) == []


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_an_idle_pool_worker_goes_with_its_parent(tmp_path: Path) -> None:
    # a ProcessPoolExecutor worker holds its call queue's write end itself: without the watch
    # it waits on that queue forever once its parent is gone
    assert _children_after_parent_sigkill(POOL_WORKER, tmp_path) == []


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
@pytest.mark.parametrize("setup", [STANDBY, REPORT_WORKERS], ids=["standby-loop", "report-worker"])
def test_our_children_go_with_a_parent_killed_mid_spawn(setup: str, tmp_path: Path) -> None:
    assert _children_after_parent_sigkill(setup, tmp_path) == []


def _double(x: int) -> int:
    return 2 * x


def test_a_guarded_child_runs_its_target() -> None:
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=SPAWN) as pool:
        assert pool.submit(_double, 21).result(timeout=60) == 42
    process = SPAWN.Process(target=os._exit, args=(7,))
    process.start()
    process.join(60)
    assert process.exitcode == 7
