"""The MPC's per-tick explanation travels in the telemetry (``stiffness_driver``) and in the
dashboard's frames (``k_driver``): the term that moved the stiffness, and which way."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from backend.frames import FrameContext, frame_json
from controller.control.base import make_controller
from controller.runtime.loop import RealTimeLoop
from controller.runtime.plant import make_plant
from controller.runtime.telemetry import DRIVER_CODES, PACKED_COLUMNS, TelemetryFrame
from controller.runtime.timing import ManualClock
from controller.system.setup import SimulationSetup


def _frames(kind: str, steps: int = 2) -> list[TelemetryFrame]:
    setup = replace(SimulationSetup(seed=3), schedule="swing")
    frames: list[TelemetryFrame] = []
    loop = RealTimeLoop(
        make_plant("sim", setup),
        make_controller(kind),
        setup,
        clock=ManualClock(),
        publish=frames.append,
    )
    loop.start()
    try:
        loop.run(steps * loop.phase.ticks_per_step)
    finally:
        loop.stop(finished=True)
    return frames


def test_the_mpc_frames_carry_the_term_that_moved_the_stiffness() -> None:
    assert {f"stiffness_driver[{j}]" for j in ("hip", "knee", "ankle")} <= set(PACKED_COLUMNS)
    frames = _frames("mpc")
    knee = np.array([f.stiffness_driver[1] for f in frames])
    k = np.array([f.robot_stiffness_nm_per_rad[1] for f in frames])
    assert set(np.unique(knee)) <= set(DRIVER_CODES.values()) | {0}
    moved = knee != 0
    assert moved.sum() > 10  # the MPC moves the knee's stiffness and says why
    # the sign is the direction the stiffness moved at that tick
    dk = np.diff(k)
    assert np.all(
        np.sign(knee[1:][moved[1:] & (np.abs(dk) > 1e-3)])
        == np.sign(dk[moved[1:] & (np.abs(dk) > 1e-3)])
    )
    # a passive joint is never explained; a packed row keeps the column
    assert np.all(np.array([f.stiffness_driver[0] for f in frames]) == 0)
    row = frames[len(frames) // 2].pack()
    assert np.allclose(
        TelemetryFrame.unpack(row).stiffness_driver, frames[len(frames) // 2].stiffness_driver
    )
    ctx = FrameContext(present=("hip", "knee", "ankle"), active=np.array([False, True, False]))
    out = frame_json(row, ctx, 0.0)
    assert out["joints"]["knee"]["k_driver"] == int(frames[len(frames) // 2].stiffness_driver[1])


def test_a_controller_that_explains_nothing_leaves_zeros() -> None:
    frames = _frames("fixed", steps=1)
    assert all(not np.any(f.stiffness_driver) for f in frames)
