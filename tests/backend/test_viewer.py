"""The 3D leg view: geometry from the angle conventions, a real viser server and its feed.

The WebSocket test decodes viser's wire format (documented in viser's
``infra/_infra.py:_message_producer``: two little-endian uint64 sizes, a zstd-compressed
msgpack payload, then 8-byte aligned raw array buffers) and checks that what a browser
receives is the pose computed here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any
from urllib.parse import parse_qs, urlsplit

import httpx
import msgspec
import numpy as np
import pytest
import viser
import zstandard
from websockets.sync.client import connect

from backend.viewer import (
    LEG_SPACING_M,
    LegViewer,
    ViewerFeed,
    ViewSnapshot,
    sagittal_points,
    snapshot_from_frame,
)
from controller.errors import ConfigError
from controller.model.conventions import clinical_deg_to_model_rad
from controller.model.gait import GaitReference
from controller.runtime.telemetry import TelemetryFrame

LENGTHS_M = np.array([0.434, 0.435, 0.269])  # Winter's fractions of a 1.77 m subject


def clinical(hip_deg: float, knee_deg: float, ankle_deg: float) -> np.ndarray:
    return clinical_deg_to_model_rad([hip_deg, knee_deg, ankle_deg])


def make_snapshot(**changes: Any) -> ViewSnapshot:
    fields: dict[str, Any] = {
        "t_s": 1.5,
        "phase": 0.7,
        "q_rad": clinical(20.0, 50.0, -5.0),
        "q_ref_rad": clinical(25.0, 60.0, 0.0),
        "q_other_rad": clinical(-10.0, 5.0, 10.0),
        "tau_robot_nm": np.array([0.0, 30.0, 0.0]),
        "active": (False, True, False),
        "torque_limit_nm": 60.0,
        "safety_state": "ok",
    }
    fields.update(changes)
    return ViewSnapshot(**fields)


@pytest.fixture(scope="module")
def viewer() -> Iterator[LegViewer]:
    view = LegViewer(LENGTHS_M, port=0)
    try:
        yield view
    finally:
        view.close()


# -- geometry -------------------------------------------------------------------------


def test_upright_leg_hangs_below_the_hip_with_the_foot_forward() -> None:
    l1, l2, l3 = LENGTHS_M
    points = sagittal_points(clinical(0.0, 0.0, 0.0), LENGTHS_M)
    expected = np.array([[0, 0, l1 + l2], [0, 0, l2], [0, 0, 0], [l3, 0, 0]])
    np.testing.assert_allclose(points, expected, atol=1e-12)


def test_knee_flexion_moves_the_ankle_backward_and_hip_flexion_the_knee_forward() -> None:
    l1, l2, _ = LENGTHS_M
    hip = np.array([0.3, -0.1, 1.0])
    knee_flexed = sagittal_points(clinical(0.0, 30.0, 0.0), LENGTHS_M, hip)
    np.testing.assert_allclose(knee_flexed[1], hip - [0, 0, l1], atol=1e-12)
    ankle_from_knee = knee_flexed[2] - knee_flexed[1]
    assert ankle_from_knee[0] == pytest.approx(-l2 * math.sin(math.radians(30.0)), abs=1e-12)
    assert ankle_from_knee[2] == pytest.approx(-l2 * math.cos(math.radians(30.0)), abs=1e-12)

    hip_flexed = sagittal_points(clinical(20.0, 0.0, 0.0), LENGTHS_M, hip)
    assert hip_flexed[1, 0] - hip[0] == pytest.approx(l1 * math.sin(math.radians(20.0)))

    dorsiflexed = sagittal_points(clinical(0.0, 0.0, 15.0), LENGTHS_M, hip)
    assert dorsiflexed[3, 2] > dorsiflexed[2, 2]  # toes up
    np.testing.assert_allclose(dorsiflexed[:, 1], hip[1])  # the sagittal plane


def test_segment_lengths_are_kept_at_any_pose(rng: np.random.Generator) -> None:
    for q in rng.uniform(-math.pi, math.pi, size=(20, 3)):
        points = sagittal_points(q, LENGTHS_M)
        np.testing.assert_allclose(np.linalg.norm(np.diff(points, axis=0), axis=1), LENGTHS_M)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"q_rad": [0.0, 0.0]}, "view.q_rad"),
        ({"lengths_m": [0.4, -0.4, 0.2]}, "viewer.segment_lengths_m"),
        ({"hip_xyz": [0.0, math.nan, 1.0]}, "view.hip_xyz"),
    ],
)
def test_sagittal_points_rejects_bad_input(kwargs: dict[str, Any], field: str) -> None:
    args: dict[str, Any] = {"q_rad": clinical(0, 0, 0), "lengths_m": LENGTHS_M, **kwargs}
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        sagittal_points(**args)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"safety_state": "fine"}, "view.safety_state"),
        ({"torque_limit_nm": 0.0}, "view.torque_limit_nm"),
        ({"tau_robot_nm": np.zeros(4)}, "view.tau_robot_nm"),
        ({"active": (True, False)}, "view.active"),
    ],
)
def test_snapshot_rejects_bad_fields(changes: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        make_snapshot(**changes)


def test_snapshot_from_frame_draws_the_other_leg_half_a_cycle_later() -> None:
    gait = GaitReference.from_dataset()
    q = clinical(10.0, 40.0, -3.0)
    frame = TelemetryFrame(
        t_s=3.25,
        step=4,
        tick=31,
        phase=0.8,
        subphase=2,
        q_rad=q,
        q_desired_rad=gait.sample(0.8).q_rad,
        qd_rad_s=np.zeros(3),
        tau_command_nm=np.array([0.0, 12.0, 0.0]),
        tau_robot_nm=np.array([0.0, 11.0, 0.0]),
        tau_user_estimate_nm=np.full(3, np.nan),
        robot_stiffness_nm_per_rad=np.array([0.0, 80.0, 0.0]),
        robot_damping_nms_per_rad=np.zeros(3),
    )
    snap = snapshot_from_frame(frame, gait, (False, True, False), 60.0, "warning")
    np.testing.assert_allclose(snap.q_other_rad, gait.sample(0.3).q_rad)
    assert not np.allclose(snap.q_other_rad, gait.sample(0.8).q_rad, atol=1e-3)
    np.testing.assert_array_equal(snap.q_rad, q)
    np.testing.assert_array_equal(snap.q_ref_rad, frame.q_desired_rad)
    np.testing.assert_array_equal(snap.tau_robot_nm, frame.tau_robot_nm)
    assert (snap.t_s, snap.phase, snap.safety_state) == (3.25, 0.8, "warning")
    assert snap.active == (False, True, False)


# -- the server -----------------------------------------------------------------------


def test_viewer_rejects_bad_arguments() -> None:
    with pytest.raises(ConfigError, match=r"viewer\.port"):
        LegViewer(LENGTHS_M, port=70000)
    with pytest.raises(ConfigError, match=r"viewer\.segment_lengths_m"):
        LegViewer([0.4, 0.4], port=0)


def test_viewer_serves_its_client_page(viewer: LegViewer) -> None:
    assert viewer.port > 0
    response = httpx.get(f"http://127.0.0.1:{viewer.port}/", timeout=5.0)
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    assert "<html" in response.text.lower()

    url = viewer.client_url("127.0.0.1")
    query = parse_qs(urlsplit(url).query, keep_blank_values=True)
    assert query["websocket"] == [f"ws://127.0.0.1:{viewer.port}"]
    assert "hideViserLogo" in query
    assert httpx.get(url, timeout=5.0).status_code == 200


def _decode_window(raw: bytes) -> list[dict[str, Any]]:
    """One viser message window: zstd msgpack with raw array buffers appended."""
    compressed_size = int.from_bytes(raw[8:16], "little")
    end = 16 + compressed_size
    payload = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(raw[16:end]))
    buffers = []
    for size in payload["binaryBufferLengths"]:
        end += (8 - end % 8) % 8
        buffers.append(raw[end : end + size])
        end += size

    def resolve(value: Any) -> Any:
        if isinstance(value, dict):
            if "__binary_index" in value and "dtype" in value:
                return np.frombuffer(buffers[value["__binary_index"]], dtype=value["dtype"])
            return {k: resolve(v) for k, v in value.items()}
        if isinstance(value, list):
            return [resolve(v) for v in value]
        return value

    return resolve(payload["messages"])


def _midpoints(q: np.ndarray, hip_y_m: float) -> np.ndarray:
    points = sagittal_points(q, LENGTHS_M, (0.0, hip_y_m, LENGTHS_M[0] + LENGTHS_M[1]))
    return 0.5 * (points[:-1] + points[1:])


def _receive_scene_updates(
    ws: Any, done: Callable[[dict[str, Any]], bool], timeout_s: float = 5.0
) -> dict[str, Any]:
    """Latest value of each ``node:property`` update received, until ``done`` holds."""
    seen: dict[str, Any] = {}
    deadline = time.monotonic() + timeout_s
    while not done(seen):
        remaining_s = deadline - time.monotonic()
        assert remaining_s > 0, f"scene updates so far: {sorted(seen)}"
        raw = ws.recv(timeout=remaining_s)
        assert isinstance(raw, bytes)
        for message in _decode_window(raw):
            if message["type"] == "SceneNodeUpdateMessage":
                for prop, value in message["updates"].items():
                    seen[f"{message['name']}:{prop}"] = value
    return seen


def test_a_websocket_client_receives_the_drawn_pose(viewer: LegViewer) -> None:
    snap = make_snapshot(safety_state="warning", tau_robot_nm=np.array([0.0, 60.0, 0.0]))
    hip_y = -0.5 * LEG_SPACING_M
    want_legs = _midpoints(snap.q_rad, hip_y)

    def drawn(seen: dict[str, Any]) -> bool:
        positions = seen.get("/legs:batched_positions")
        return (
            positions is not None
            and np.allclose(positions.reshape(-1, 3)[:3], want_legs, atol=1e-6)
            and {"/reference:batched_positions", "/legs:batched_colors"} <= seen.keys()
            and {"/legs:batched_scales", "/status:text"} <= seen.keys()
        )

    viewer.show_idle("no session running")
    with connect(
        f"ws://127.0.0.1:{viewer.port}",
        subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
        max_size=None,
    ) as ws:
        viewer.update(snap)
        seen = _receive_scene_updates(ws, drawn)

    np.testing.assert_allclose(
        seen["/reference:batched_positions"].reshape(-1, 3),
        _midpoints(snap.q_ref_rad, hip_y),
        atol=1e-6,
    )
    colours = seen["/legs:batched_colors"].reshape(-1, 3)
    hinges = colours[6:9]
    assert hinges[1, 0] > 200 and hinges[1, 2] < 60  # knee torque at the limit: red
    np.testing.assert_array_equal(hinges[0], hinges[2])  # passive hip and ankle: grey
    assert hinges[0, 0] == hinges[0, 1] == hinges[0, 2]
    assert "WARNING" in seen["/status:text"]

    # Only the knee is actuated: links on the thigh and shank, none on the foot.
    scales = seen["/legs:batched_scales"].reshape(-1, 3)
    np.testing.assert_allclose(scales[3:6, 2], [0.8 * LENGTHS_M[0], 0.8 * LENGTHS_M[1], 0.0])
    # The knee's bar sits on the side a positive (counter-clockwise) torque turns the shank.
    points = sagittal_points(snap.q_rad, LENGTHS_M)
    shank = points[2] - points[1]
    ccw_normal = np.array([-shank[2], 0.0, shank[0]])
    bar = seen["/legs:batched_positions"].reshape(-1, 3)[10]
    assert np.dot(bar - want_legs[1], ccw_normal) > 0.0
    assert scales[10, 2] == pytest.approx(0.25) and scales[9, 2] == scales[11, 2] == 0.0


def test_non_finite_angles_keep_the_last_pose(viewer: LegViewer) -> None:
    snap = make_snapshot()
    viewer.update(snap)
    viewer.update(make_snapshot(q_rad=np.full(3, np.nan), q_other_rad=[0.0, math.nan, 0.0]))
    shown = viewer.shown_q_rad
    np.testing.assert_array_equal(shown[0], snap.q_rad)
    np.testing.assert_array_equal(shown[2], snap.q_other_rad)
    viewer.show_idle("no session running")
    np.testing.assert_allclose(viewer.shown_q_rad[0], clinical(0.0, 0.0, 0.0))
    assert viewer.status_text == "no session running"


# -- the feed -------------------------------------------------------------------------


@pytest.mark.parametrize("rate_hz", [5.0, 120.0, math.nan, "fast"])
def test_feed_rejects_a_rate_outside_10_to_60_hz(viewer: LegViewer, rate_hz: Any) -> None:
    with pytest.raises(ConfigError, match=r"viewer\.rate_hz.*10\.\.60"):
        ViewerFeed(viewer, lambda: None, rate_hz=rate_hz)


def test_feed_updates_at_about_its_rate(viewer: LegViewer) -> None:
    snap = make_snapshot(safety_state="estop")
    feed = ViewerFeed(viewer, lambda: snap, rate_hz=30.0).start()
    try:
        time.sleep(1.0)
    finally:
        feed.stop()
    assert not feed.running
    assert 5 <= feed.updates <= 60, feed.updates
    assert feed.errors == 0
    assert viewer.status_text.startswith("E-STOP")


def test_feed_shows_idle_once_per_idle_spell(viewer: LegViewer) -> None:
    live = {"on": False}
    snap = make_snapshot()

    def source() -> ViewSnapshot | None:
        return snap if live["on"] else None

    with ViewerFeed(viewer, source, rate_hz=60.0, idle_message="waiting for a session") as feed:
        time.sleep(0.3)
        assert (feed.idle_updates, feed.updates) == (1, 0)
        assert viewer.status_text == "waiting for a session"
        live["on"] = True
        time.sleep(0.3)
        assert feed.updates >= 3
        live["on"] = False
        time.sleep(0.3)
    assert feed.idle_updates == 2
    assert viewer.status_text == "waiting for a session"


def test_close_is_idempotent_and_frees_the_port() -> None:
    view = LegViewer(LENGTHS_M, port=0)
    port = view.port
    view.close()
    view.close()
    view.update(make_snapshot())  # ignored after close
    with pytest.raises(httpx.TransportError):
        httpx.get(f"http://127.0.0.1:{port}/", timeout=2.0)
