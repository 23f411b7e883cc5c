"""The loop's spool: every frame in order with its tick, a header that says what it holds, and a
full disk that costs frames (counted, with their span), never the loop."""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from controller.runtime.spool import (
    HEADER_BYTES,
    SpoolError,
    SpoolReader,
    SpoolWriter,
    list_spools,
    spool_path,
)
from controller.runtime.telemetry import PACKED_COLUMNS, TelemetryFrame

DT_S = 0.005


def frame(k: int) -> TelemetryFrame:
    values = np.arange(3, dtype=float) + k
    return TelemetryFrame(k * DT_S, k // 200, k % 200, (k % 200) / 200, 1, *([values] * 8))


def test_rows_ticks_and_header_round_trip(tmp_path: Path) -> None:
    path = spool_path(tmp_path / "spool", 7)
    writer = SpoolWriter(path, 7, meta={"store": "sqlite:///x", "dt_s": DT_S}, sync_interval_s=0.05)
    with SpoolReader(path) as reader:
        empty = reader.header()
        assert (empty.rows, empty.first_tick, empty.last_tick, empty.closed) == (0, -1, -1, False)
        for k in range(450):
            assert writer.append(frame(k))
            if k == 99:  # a reader while the loop writes: exactly what was written so far
                live = reader.header()
                assert (live.rows, live.last_tick) == (100, 99)
        writer.close()
        writer.close()  # idempotent
        header = reader.header()
        assert header.session_id == 7 and header.loop_pid == os.getpid()
        assert header.columns == PACKED_COLUMNS and header.meta["store"] == "sqlite:///x"
        assert (header.rows, header.first_tick, header.last_tick) == (450, 0, 449)
        assert header.closed and header.lost == 0
        rows = np.concatenate(list(reader.batches(0, header.rows, 128)))
    np.testing.assert_array_equal(rows, np.stack([frame(k).pack() for k in range(450)]))
    # the rows, and the disk allocated ahead of them (the header's count says which are rows)
    assert path.stat().st_size >= HEADER_BYTES + 450 * 4 * len(PACKED_COLUMNS)
    assert list_spools(tmp_path / "spool") == [path]
    assert not writer.append(frame(450))  # closed: refused, never raises


def test_a_file_that_is_not_a_spool_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "session-3.spool"
    bad.write_bytes(b"not a spool" + bytes(5000))
    with pytest.raises(SpoolError, match="not an exotutor spool"):
        SpoolReader(bad)
    with pytest.raises(SpoolError, match="header of 11 bytes"):
        bad.write_bytes(b"short spool")
        SpoolReader(bad)
    with pytest.raises(SpoolError, match="spool"):  # its directory cannot be made: a file
        SpoolWriter(bad / "session-4.spool", 4)


@contextlib.contextmanager
def small_tmpfs(parent: Path, size_kib: int) -> Iterator[Path]:
    """A real, tiny filesystem (a full disk within a few hundred frames); root only."""
    mount = parent / f"tmpfs-{uuid.uuid4().hex[:8]}"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_disk_costs_counted_frames_never_the_loop(tmp_path: Path) -> None:
    with small_tmpfs(tmp_path, 64) as disk:
        filler = disk / "filler"
        filler.write_bytes(bytes(16 * 1024))
        # no disk allocated ahead: the frames past the free space are refused and counted
        writer = SpoolWriter(disk / "session-1.spool", 1, sync_interval_s=0.05, ahead_rows=0)
        accepted = [writer.append(frame(k)) for k in range(1000)]  # more than the disk holds
        full = accepted.index(False)
        assert 0 < full < 1000 and not any(accepted[full:])
        filler.unlink()  # space again: the next frames are written
        resumed = [writer.append(frame(k)) for k in range(1000, 1100)]
        assert all(resumed)
        writer.close()
        with SpoolReader(disk / "session-1.spool") as reader:
            header = reader.header()
            rows = reader.read(0, header.rows)
    assert header.rows == full + 100 and header.lost == 1000 - full
    assert header.last_tick == 1099  # the loop's tick, losses included
    assert header.lost_first_t_s == pytest.approx(full * DT_S)
    assert header.lost_last_t_s == pytest.approx(999 * DT_S)
    t = rows[:, 0].astype(np.float64)
    np.testing.assert_allclose(t[:full], np.arange(full) * DT_S, atol=1e-6)
    np.testing.assert_allclose(t[full:], np.arange(1000, 1100) * DT_S, rtol=1e-6)


@pytest.mark.parametrize("ahead_rows", [600, 2000])
def test_a_disk_filled_after_the_start_loses_no_frame_it_had_allocated(
    tmp_path: Path, ahead_rows: int
) -> None:
    with small_tmpfs(tmp_path, 1024) as disk:
        writer = SpoolWriter(
            disk / "session-2.spool", 2, sync_interval_s=0.02, ahead_rows=ahead_rows
        )
        assert writer.allocated_rows == ahead_rows
        with (disk / "filler").open("wb") as out, contextlib.suppress(OSError):
            while True:  # every free block taken by someone else (ENOSPC)
                out.write(bytes(65536))
                out.flush()
        accepted = [writer.append(frame(k)) for k in range(ahead_rows)]
        time.sleep(0.1)  # the sync thread tries to top up: no space, logged, nothing lost
        writer.close()
        with SpoolReader(disk / "session-2.spool") as reader:
            header = reader.header()
            rows = reader.read(0, header.rows)
    assert all(accepted) and header.lost == 0 and header.rows == ahead_rows
    np.testing.assert_array_equal(rows, np.stack([frame(k).pack() for k in range(ahead_rows)]))


def test_the_loop_process_spools_every_tick_and_closes_the_spool(tmp_path: Path) -> None:
    from controller.runtime.loop_process import LoopConfig, LoopProcess

    path = spool_path(tmp_path, 5)
    config = LoopConfig(
        max_ticks=300, autostart=True, spool_path=str(path), session_id=5, spool_meta={"a": 1}
    )
    with LoopProcess(config) as proc:
        assert proc.wait_for("finished", 60.0)
        ring = proc.reader(from_start=True).read()
        pid = proc.pid
    with SpoolReader(path) as reader:
        header = reader.header()
        rows = reader.read(0, header.rows)
    assert header.session_id == 5 and header.loop_pid == pid and header.meta["a"] == 1
    assert (header.rows, header.first_tick, header.last_tick) == (300, 0, 299)
    assert header.closed and header.lost == 0
    np.testing.assert_array_equal(rows, ring)  # the same frames the dashboard's ring had
    np.testing.assert_allclose(rows[:, 0], np.arange(300) * DT_S, atol=1e-6)
