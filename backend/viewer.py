"""The 3D leg view: a viser server that draws both legs' sagittal pose from the live loop.

Why viser: it serves its own browser client (HTTP and WebSocket on one port) from a daemon
thread, so the dashboard embeds it in an ``<iframe>`` and the backend only hands it a pose
now and then. It is not an ASGI app and runs beside FastAPI on its own port.

What is drawn (world frame: x forward, y to the subject's left, z up; the model's sagittal
plane is x-z, seen from the subject's right, where the model's counter-clockwise angles are
counter-clockwise on screen):

* the exoskeleton leg (nearer the camera): thigh, shank and foot as cylinders, an exoskeleton
  link (dark bar on the outer side) on every segment next to an actuated joint, and a hinge
  disc at each joint coloured by the robot torque, blue at 0 to red at the torque limit
  (passive joints grey);
* beside each actuated joint's distal segment, a bar whose length is ``|tau| / limit``
  (0.25 m at the limit) on the side the torque pushes that segment;
* the reference pose of that leg as a translucent ghost;
* the other leg (the reference half a cycle later), and a pelvis bar coloured by the safety
  state (green ok, amber warning, orange stopped, red e-stop), with a label above it.

Cost. Each viser property write is one message and, outside an atomic block, one wake-up of
viser's event loop (a socket write). Everything moving lives in two batched meshes, so one
:meth:`LegViewer.update` writes six arrays and a label inside one ``server.atomic()`` block.
Viser coalesces messages per property and sends at most one window every 1/60 s, so a slow
browser gets the latest pose, never a backlog.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np
import viser
from numpy.typing import ArrayLike, NDArray

from controller.errors import ConfigError
from controller.model.conventions import clinical_deg_to_model_rad
from controller.model.gait import GaitReference, wrap_phase
from controller.model.kinematics import chain_points
from controller.runtime.alarms import SAFETY_STATE_LABELS, SAFETY_STATES

if TYPE_CHECKING:
    from controller.runtime.telemetry import TelemetryFrame

logger = logging.getLogger(__name__)

RATE_RANGE_HZ: tuple[float, float] = (10.0, 60.0)
"""Feed rates accepted by :class:`ViewerFeed`: the browser draws at 60 Hz at most; 10-20 Hz
keeps a clinic PC's page and telemetry fluid (each update is a scene redraw there), and is
still a readable stride."""

SEGMENT_LENGTH_RANGE_M: tuple[float, float] = (0.01, 1.5)
"""Accepted segment lengths, m (a 1.90 m subject's thigh is 0.47 m)."""

STANDING_MODEL_RAD: NDArray[np.float64] = clinical_deg_to_model_rad([0.0, 0.0, 0.0])
"""Upright stance (clinical hip, knee, ankle all 0 deg) in the model convention."""

DEFAULT_IDLE_MESSAGE = "no session running"

LEG_SPACING_M = 0.20
"""Lateral distance between the two hips, m."""

# Drawing sizes, m.
_SEGMENT_RADIUS_M = np.array([0.055, 0.042, 0.030])
_GHOST_RADIUS_FACTOR = 1.15
_LINK_RADIUS_M = 0.016
_LINK_LENGTH_FRACTION = 0.8
_LINK_OFFSET_M = 0.075
_HINGE_RADIUS_M = 0.05
_HINGE_WIDTH_M = 0.15
_BAR_RADIUS_M = 0.014
_BAR_MAX_LENGTH_M = 0.25
_PELVIS_RADIUS_M = 0.06

# Colours (RGB, 0-255).
_SKIN = np.array([214, 170, 135])
_SKIN_OTHER = np.array([180, 150, 125])
_EXO_LINK = np.array([55, 60, 72])
_PASSIVE_GREY = np.array([150, 150, 150])
_TORQUE_ZERO = np.array([40, 90, 235])
_TORQUE_LIMIT = np.array([235, 30, 30])
_GHOST = (110, 200, 255)
_GHOST_OPACITY = 0.35
_SAFETY_COLOUR: dict[str, NDArray[np.int64]] = {
    "ok": np.array([60, 180, 75]),
    "warning": np.array([255, 185, 0]),
    "stopped": np.array([245, 120, 0]),
    "estop": np.array([220, 0, 0]),
}

# Instance layout of the opaque batched mesh.
_SEG = slice(0, 3)  # exoskeleton leg: thigh, shank, foot
_LINK = slice(3, 6)  # exoskeleton links on those segments
_HINGE = slice(6, 9)  # hip, knee, ankle hinges of the exoskeleton leg
_BAR = slice(9, 12)  # torque bars, one per joint
_OTHER_SEG = slice(12, 15)  # the other leg's segments
_OTHER_HINGE = slice(15, 18)  # and its joints
_PELVIS = 18
_N_INSTANCES = 19

_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_Q_LATERAL = np.array([math.cos(-math.pi / 4.0), math.sin(-math.pi / 4.0), 0.0, 0.0])
"""Turns the cylinder's axis (+z) onto +y: hinges and the pelvis lie along the lateral axis."""


@dataclass(frozen=True, slots=True)
class ViewSnapshot:
    """What the view shows at one instant; built by the feed, never by the control loop.

    Angles are in the model convention of :mod:`controller.model.conventions` (rad). A
    non-finite angle vector keeps that leg's last pose; a non-finite torque draws as zero.

    Attributes:
        t_s: session time, s.
        phase: gait-cycle phase of the exoskeleton leg, 0-1.
        q_rad: ``(3,)`` measured hip, knee, ankle angles, rad.
        q_ref_rad: ``(3,)`` reference pose (drawn as a translucent ghost), rad.
        q_other_rad: ``(3,)`` the other leg's pose, rad.
        tau_robot_nm: ``(3,)`` robot torque per joint, N·m, model signs.
        active: which joints the exoskeleton actuates (hip, knee, ankle).
        torque_limit_nm: torque drawn at full colour and full bar length, N·m, > 0.
        safety_state: one of :data:`~controller.runtime.alarms.SAFETY_STATES`.

    Raises:
        ConfigError: a vector that is not three numbers, ``active`` not three flags, a
            non-positive torque limit or an unknown safety state (the message names the
            field).
    """

    t_s: float
    phase: float
    q_rad: NDArray[np.float64]
    q_ref_rad: NDArray[np.float64]
    q_other_rad: NDArray[np.float64]
    tau_robot_nm: NDArray[np.float64]
    active: tuple[bool, bool, bool]
    torque_limit_nm: float
    safety_state: str

    def __post_init__(self) -> None:
        for name in ("q_rad", "q_ref_rad", "q_other_rad", "tau_robot_nm"):
            object.__setattr__(self, name, _vector3(f"view.{name}", getattr(self, name)))
        if len(self.active) != 3:
            raise ConfigError(
                f"view.active must be three flags (hip, knee, ankle), got {self.active!r}"
            )
        object.__setattr__(self, "active", tuple(bool(a) for a in self.active))
        if not (math.isfinite(self.torque_limit_nm) and self.torque_limit_nm > 0.0):
            raise ConfigError(
                "view.torque_limit_nm must be a finite number > 0 N·m, "
                f"got {self.torque_limit_nm!r}"
            )
        if self.safety_state not in SAFETY_STATES:
            raise ConfigError(
                f"view.safety_state must be one of {', '.join(SAFETY_STATES)}, "
                f"got {self.safety_state!r}"
            )


def _vector3(field: str, value: ArrayLike) -> NDArray[np.float64]:
    """``value`` as a float (3,) array, or ConfigError naming ``field``."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{field} must be three numbers (hip, knee, ankle)") from err
    if array.shape != (3,):
        raise ConfigError(
            f"{field} must be three numbers (hip, knee, ankle), got shape {array.shape}"
        )
    return array


def _check_lengths(lengths_m: ArrayLike) -> NDArray[np.float64]:
    """Segment lengths as a (3,) array within :data:`SEGMENT_LENGTH_RANGE_M`."""
    lengths = _vector3("viewer.segment_lengths_m", lengths_m)
    low, high = SEGMENT_LENGTH_RANGE_M
    if not np.all((lengths >= low) & (lengths <= high)):
        raise ConfigError(
            f"viewer.segment_lengths_m must be three lengths in {low:g}..{high:g} m "
            f"(thigh, shank, foot), got {lengths.tolist()}"
        )
    return lengths


def _chain(
    q_rad: NDArray[np.float64], lengths_m: NDArray[np.float64], hip_xyz: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The model's forward kinematics placed in the world: the sagittal plane is x-z.

    Args:
        q_rad: ``(..., 3)`` model angles, rad.
        lengths_m: ``(3,)`` link lengths, m.
        hip_xyz: ``(..., 3)`` hip positions, m.

    Returns:
        ``(points (..., 4, 3), phi (..., 3), cos phi, sin phi)``.
    """
    planar, phi = chain_points(q_rad, lengths_m)
    points = np.empty((*planar.shape[:-1], 3))
    hip = np.asarray(hip_xyz, dtype=float)[..., None, :]
    points[..., 0] = planar[..., 0] + hip[..., 0]
    points[..., 1] = hip[..., 1]
    points[..., 2] = planar[..., 1] + hip[..., 2]
    return points, phi, np.cos(phi), np.sin(phi)


def sagittal_points(
    q_rad: ArrayLike, lengths_m: ArrayLike, hip_xyz: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Hip, knee, ankle and toe positions of one leg in the viewer's world frame.

    World frame: x forward, y lateral (to the subject's left), z up; the leg moves in the
    x-z plane through the hip. Upright stance, model ``(-pi/2, 0, pi/2)`` (clinical 0, 0, 0),
    hangs the thigh and shank straight down from the hip with the foot pointing forward.

    Args:
        q_rad: model angles ``[theta_H, theta_K, theta_A]``, rad (NaN gives NaN points).
        lengths_m: thigh, shank and foot (ankle-to-toe) lengths, m.
        hip_xyz: hip position, m; default ``(0, 0, thigh + shank)``, so an upright leg's
            ankle is at height 0.

    Returns:
        ``(4, 3)`` array: hip, knee, ankle, toe, m.

    Raises:
        ConfigError: angles or lengths that are not three numbers, lengths outside
            0.01..1.5 m, or a hip position that is not three finite numbers.
    """
    q = _vector3("view.q_rad", q_rad)
    lengths = _check_lengths(lengths_m)
    if hip_xyz is None:
        hip = np.array([0.0, 0.0, lengths[0] + lengths[1]])
    else:
        hip = _vector3("view.hip_xyz", hip_xyz)
        if not np.all(np.isfinite(hip)):
            raise ConfigError(f"view.hip_xyz must be three finite numbers, got {hip.tolist()}")
    return _chain(q, lengths, hip)[0]


def snapshot_from_frame(
    frame: TelemetryFrame,
    gait: GaitReference,
    active: Sequence[bool],
    torque_limit_nm: float,
    safety_state: str,
) -> ViewSnapshot:
    """The view of one telemetry frame: the other leg is the reference half a cycle on.

    In symmetric walking the contralateral leg repeats the same cycle shifted by half a
    stride, which is also how :mod:`controller.model.gait` splits the swing sub-phases.

    Args:
        frame: the latest frame of the live loop.
        gait: the session's gait reference (for the other leg).
        active: which joints are actuated (hip, knee, ankle).
        torque_limit_nm: the exoskeleton's torque limit, N·m.
        safety_state: one of :data:`~controller.runtime.alarms.SAFETY_STATES`.

    Raises:
        ConfigError: as :class:`ViewSnapshot`.
    """
    other = gait.sample(wrap_phase(frame.phase + 0.5)).q_rad
    flags = tuple(bool(a) for a in active)
    if len(flags) != 3:
        raise ConfigError(f"view.active must be three flags (hip, knee, ankle), got {active!r}")
    return ViewSnapshot(
        t_s=float(frame.t_s),
        phase=float(frame.phase),
        q_rad=frame.q_rad,
        q_ref_rad=frame.q_desired_rad,
        q_other_rad=other,
        tau_robot_nm=frame.tau_robot_nm,
        active=(flags[0], flags[1], flags[2]),
        torque_limit_nm=float(torque_limit_nm),
        safety_state=safety_state,
    )


def _cylinder_mesh(sides: int = 16) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """A closed unit cylinder (radius 1, height 1, axis +z, centred), outward winding.

    The caps have their own vertices so smooth shading does not round the rims.
    """
    angle = 2.0 * np.pi * np.arange(sides) / sides
    ring = np.column_stack([np.cos(angle), np.sin(angle), np.zeros(sides)])
    half_height = np.array([0.0, 0.0, 0.5])
    bottom, top = ring - half_height, ring + half_height
    vertices = np.vstack([bottom, top, bottom, top, [[0, 0, -0.5], [0, 0, 0.5]]])
    i = np.arange(sides)
    j = (i + 1) % sides
    n = sides
    side = np.concatenate([np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i])])
    bottom_cap = np.column_stack([np.full(n, 4 * n), 2 * n + j, 2 * n + i])
    top_cap = np.column_stack([np.full(n, 4 * n + 1), 3 * n + i, 3 * n + j])
    faces = np.vstack([side, bottom_cap, top_cap])
    return vertices.astype(np.float32), faces.astype(np.uint32)


class LegViewer:
    """A viser server showing both legs, the reference ghost and the robot torque.

    Thread-safe: :meth:`update`, :meth:`show_idle` and :meth:`close` take one lock, so a feed
    thread and the application's shutdown may call them concurrently. After :meth:`close`,
    updates are ignored.

    Args:
        segment_lengths_m: thigh, shank and foot lengths, m (e.g.
            ``controller.model.anthropometry.human_segments(subject).length_m``).
        host: interface to bind; ``"0.0.0.0"`` serves every interface.
        port: port to bind, 0 for any free one; viser steps to the next port when it is busy
            (read :attr:`port`).

    Raises:
        ConfigError: segment lengths outside 0.01..1.5 m, or a port outside 0..65535.
    """

    def __init__(
        self, segment_lengths_m: Sequence[float], host: str = "127.0.0.1", port: int = 8080
    ) -> None:
        self._lengths = _check_lengths(segment_lengths_m)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(f"viewer.port must be an integer in 0..65535, got {port!r}")
        if not isinstance(host, str) or not host:
            raise ConfigError(f"viewer.host must be a host name or address, got {host!r}")
        self._lock = threading.Lock()
        self._closed = False
        leg_height = float(self._lengths[0] + self._lengths[1])
        # One row per drawn leg: measured, reference (the ghost) and the other leg; the
        # exoskeleton leg is at -y, nearer the camera.
        self._hips = np.array(
            [
                [0.0, -0.5 * LEG_SPACING_M, leg_height],
                [0.0, -0.5 * LEG_SPACING_M, leg_height],
                [0.0, 0.5 * LEG_SPACING_M, leg_height],
            ]
        )
        self._q = np.tile(STANDING_MODEL_RAD, (3, 1))
        self._active: tuple[bool, bool, bool] = (False, False, False)
        self._active_mask = np.zeros(3, dtype=bool)

        # float32: the type viser puts on the wire.
        self._wxyz = np.zeros((_N_INSTANCES, 4), dtype=np.float32)
        self._pos = np.zeros((_N_INSTANCES, 3), dtype=np.float32)
        self._scale = np.zeros((_N_INSTANCES, 3), dtype=np.float32)
        self._colour = np.zeros((_N_INSTANCES, 3))
        self._ghost_wxyz = np.zeros((3, 4), dtype=np.float32)
        self._ghost_pos = np.zeros((3, 3), dtype=np.float32)
        self._bar_normal = np.zeros((3, 3))
        self._init_static_instances()

        self._server = viser.ViserServer(host=host, port=port, label="exotutor", verbose=False)
        try:
            self._build_scene(leg_height)
        except Exception:
            self._server.stop()
            raise
        self.show_idle(DEFAULT_IDLE_MESSAGE)

    # -- construction -------------------------------------------------------------------

    def _init_static_instances(self) -> None:
        """Sizes, colours and poses that never change."""
        for segs in (_SEG, _OTHER_SEG):
            self._scale[segs, 0] = self._scale[segs, 1] = _SEGMENT_RADIUS_M
            self._scale[segs, 2] = self._lengths
        self._colour[_SEG] = _SKIN
        self._colour[_OTHER_SEG] = _SKIN_OTHER
        self._colour[_LINK] = _EXO_LINK
        self._scale[_LINK, 0] = self._scale[_LINK, 1] = _LINK_RADIUS_M
        self._scale[_BAR, 0] = self._scale[_BAR, 1] = _BAR_RADIUS_M
        for hinges in (_HINGE, _OTHER_HINGE):
            self._wxyz[hinges] = _Q_LATERAL
            self._scale[hinges] = (_HINGE_RADIUS_M, _HINGE_RADIUS_M, _HINGE_WIDTH_M)
        self._colour[_OTHER_HINGE] = _PASSIVE_GREY
        self._wxyz[_PELVIS] = _Q_LATERAL
        self._pos[_PELVIS] = 0.5 * (self._hips[0] + self._hips[2])
        self._scale[_PELVIS] = (
            _PELVIS_RADIUS_M,
            _PELVIS_RADIUS_M,
            LEG_SPACING_M + _HINGE_WIDTH_M,
        )

    def _build_scene(self, leg_height: float) -> None:
        server = self._server
        server.gui.configure_theme(show_logo=False, show_share_button=False)
        server.gui.add_markdown(
            "**exotutor leg view** (seen from the right)\n\n"
            "- beige: the exoskeleton leg (front) and the other leg\n"
            "- dark bars: exoskeleton links\n"
            "- translucent blue: reference pose\n"
            "- joint discs: robot torque, blue 0 → red at the limit; grey = passive\n"
            "- bars beside a segment: where the torque pushes it (length ∝ |τ|)\n"
            "- pelvis: safety state (green ok, amber warning, orange stopped, red e-stop)"
        )
        # From the subject's right and a little ahead, so the legs' depth offset shows.
        server.initial_camera.position = (0.45, -2.0, 0.8 * leg_height)
        server.initial_camera.look_at = (0.05, 0.0, 0.5 * leg_height)
        server.initial_camera.fov = math.radians(50.0)
        server.scene.add_grid(
            "/ground", width=2.0, height=1.2, plane="xy", cell_size=0.1, section_size=0.5
        )
        vertices, faces = _cylinder_mesh()
        self._pose_instances(np.zeros(3), 1.0, "idle")
        self._body = server.scene.add_batched_meshes_simple(
            "/legs",
            vertices,
            faces,
            batched_wxyzs=self._wxyz,
            batched_positions=self._pos,
            batched_scales=self._scale,
            batched_colors=self._colour.astype(np.uint8),
            lod="off",
        )
        ghost_scale = np.empty((3, 3), dtype=np.float32)
        ghost_scale[:, 0] = ghost_scale[:, 1] = _GHOST_RADIUS_FACTOR * _SEGMENT_RADIUS_M
        ghost_scale[:, 2] = self._lengths
        self._ghost = server.scene.add_batched_meshes_simple(
            "/reference",
            vertices,
            faces,
            batched_wxyzs=self._ghost_wxyz,
            batched_positions=self._ghost_pos,
            batched_scales=ghost_scale,
            batched_colors=_GHOST,
            opacity=_GHOST_OPACITY,
            cast_shadow=False,
            receive_shadow=False,
            lod="off",
        )
        self._label = server.scene.add_label(
            "/status",
            DEFAULT_IDLE_MESSAGE,
            position=(0.0, 0.0, leg_height + 0.2),
            anchor="bottom-center",
        )

    # -- drawing ------------------------------------------------------------------------

    def _set_active(self, active: tuple[bool, bool, bool]) -> None:
        """Show an exoskeleton link on each segment next to an actuated joint."""
        self._active = active
        self._active_mask = np.array(active)
        worn = np.array([active[0] or active[1], active[1] or active[2], active[2]])
        self._scale[_LINK, 2] = np.where(worn, _LINK_LENGTH_FRACTION * self._lengths, 0.0)

    def _pose_instances(
        self, tau_nm: NDArray[np.float64], torque_limit_nm: float, safety_state: str
    ) -> None:
        """Write every instance's pose, size and colour for the poses in ``self._q``.

        No I/O; a handful of numpy calls on (3, 3) arrays, all three legs at once.
        """
        points, phi, cos, sin = _chain(self._q, self._lengths, self._hips)
        mid = 0.5 * (points[:, :-1] + points[:, 1:])  # (leg, segment, xyz)
        # A cylinder's axis (+z) turned onto (cos phi, 0, sin phi): a rotation about +y by
        # pi/2 - phi, since R_y(b) z = (sin b, 0, cos b).
        half = 0.25 * np.pi - 0.5 * phi
        hc, hs = np.cos(half), np.sin(half)
        wxyz, pos = self._wxyz, self._pos
        for rows, leg in ((_SEG, 0), (_LINK, 0), (_OTHER_SEG, 2)):
            wxyz[rows, 0] = hc[leg]
            wxyz[rows, 2] = hs[leg]
        self._ghost_wxyz[:, 0] = hc[1]
        self._ghost_wxyz[:, 2] = hs[1]
        pos[_SEG] = mid[0]
        pos[_LINK] = mid[0]
        pos[_LINK, 1] -= _LINK_OFFSET_M  # on the outer side of the leg
        pos[_HINGE] = points[0, :-1]
        pos[_OTHER_SEG] = mid[2]
        pos[_OTHER_HINGE] = points[2, :-1]
        self._ghost_pos[:] = mid[1]

        # Robot torque: hinge and bar colour blue -> red with |tau| / limit, passive grey.
        tau = np.where(np.isfinite(tau_nm), tau_nm, 0.0)
        level = np.minimum(np.abs(tau) / torque_limit_nm, 1.0) * self._active_mask
        colours = np.where(
            self._active_mask[:, None],
            _TORQUE_ZERO + level[:, None] * (_TORQUE_LIMIT - _TORQUE_ZERO),
            _PASSIVE_GREY,
        )
        self._colour[_HINGE] = colours
        self._colour[_BAR] = colours
        # Torque bars: along the normal of the distal segment, on the side the torque turns
        # it (counter-clockwise positive: normal (-sin phi, 0, cos phi), at angle phi + pi/2,
        # i.e. the segment's half angle less pi/4).
        length = _BAR_MAX_LENGTH_M * level
        normal = self._bar_normal
        normal[:, 0] = -sin[0]
        normal[:, 2] = cos[0]
        reach = np.copysign(_SEGMENT_RADIUS_M + 0.5 * length, tau)
        pos[_BAR] = mid[0] + reach[:, None] * normal
        pos[_BAR, 1] -= _LINK_OFFSET_M
        wxyz[_BAR, 0] = (hc[0] + hs[0]) * _INV_SQRT2
        wxyz[_BAR, 2] = (hs[0] - hc[0]) * _INV_SQRT2
        self._scale[_BAR, 2] = length

        self._colour[_PELVIS] = _SAFETY_COLOUR.get(safety_state, _PASSIVE_GREY)

    def _send(self, label: str, ghost_visible: bool) -> None:
        """Hand the arrays to viser in one atomic block (one event-loop wake-up)."""
        with self._server.atomic():
            body = self._body
            body.batched_wxyzs = self._wxyz
            body.batched_positions = self._pos
            body.batched_scales = self._scale
            body.batched_colors = self._colour.astype(np.uint8)
            self._ghost.visible = ghost_visible
            if ghost_visible:
                self._ghost.batched_wxyzs = self._ghost_wxyz
                self._ghost.batched_positions = self._ghost_pos
            self._label.text = label

    def _take_poses(self, snapshot: ViewSnapshot) -> None:
        """Copy the snapshot's poses into ``self._q``; a leg with a non-finite angle stays."""
        for row, q in enumerate((snapshot.q_rad, snapshot.q_ref_rad, snapshot.q_other_rad)):
            if np.isfinite(q).all():
                self._q[row] = q

    def update(self, snapshot: ViewSnapshot) -> None:
        """Draw one snapshot: both legs, the ghost, torques and the safety state.

        Non-finite angles keep that leg's last pose. Cheap (about 0.2 ms of CPU back to
        back, a few numpy calls and seven viser property writes): call it from a 10-60 Hz
        feed thread, never from the control loop.
        """
        with self._lock:
            if self._closed:
                return
            if snapshot.active != self._active:
                self._set_active(snapshot.active)
            self._take_poses(snapshot)
            self._pose_instances(
                snapshot.tau_robot_nm, snapshot.torque_limit_nm, snapshot.safety_state
            )
            phase = f"{100.0 * snapshot.phase:.0f} %" if math.isfinite(snapshot.phase) else "–"
            label = f"{SAFETY_STATE_LABELS[snapshot.safety_state]}   t {snapshot.t_s:.1f} s   phase {phase}"
            self._send(label, ghost_visible=True)

    def show_idle(self, message: str = DEFAULT_IDLE_MESSAGE) -> None:
        """No live session: both legs upright, no torque, no ghost, ``message`` as label."""
        with self._lock:
            if self._closed:
                return
            self._q[:] = STANDING_MODEL_RAD
            self._pose_instances(np.zeros(3), 1.0, "idle")
            self._colour[_HINGE] = _PASSIVE_GREY
            self._send(message, ghost_visible=False)

    @property
    def shown_q_rad(self) -> NDArray[np.float64]:
        """The poses now drawn, ``(3, 3)``: rows measured, reference, other leg (model rad).

        After a snapshot with non-finite angles these are the last finite ones.
        """
        with self._lock:
            return self._q.copy()

    @property
    def status_text(self) -> str:
        """The label now shown above the legs (safety state, time and phase, or idle)."""
        return str(self._label.text)

    @property
    def port(self) -> int:
        """The port viser actually bound (it may differ from the one asked for)."""
        return self._server.get_port()

    @property
    def server(self) -> viser.ViserServer:
        """The underlying viser server (e.g. to add GUI elements)."""
        return self._server

    def client_url(self, host: str | None = None, hide_logo: bool = True) -> str:
        """URL of the browser client, for a link or the dashboard's ``<iframe src>``.

        The viser client reads ``?websocket=ws://host:port`` for its server and
        ``&hideViserLogo`` to hide viser's logo.

        Args:
            host: the host name the browser uses; default the bound host (``127.0.0.1``
                for ``0.0.0.0``).
            hide_logo: append ``hideViserLogo``.
        """
        if host is None:
            bound = self._server.get_host()
            host = "127.0.0.1" if bound in ("0.0.0.0", "::", "") else bound
        base = f"{host}:{self.port}"
        url = f"http://{base}/?websocket=ws://{base}"
        return url + "&hideViserLogo" if hide_logo else url

    def close(self) -> None:
        """Stop the viser server; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._server.stop()

    def __enter__(self) -> LegViewer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _check_rate(rate_hz: float) -> float:
    low, high = RATE_RANGE_HZ
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        rate = math.nan
    if isinstance(rate_hz, bool) or not low <= rate <= high:
        raise ConfigError(f"viewer.rate_hz must be in {low:g}..{high:g} Hz, got {rate_hz!r}")
    return rate


class ViewerFeed:
    """A daemon thread that draws the latest snapshot at a fixed rate.

    Every ``1 / rate_hz`` seconds it calls ``source()``; a snapshot goes to
    :meth:`LegViewer.update`, ``None`` (no live session) to :meth:`LegViewer.show_idle`
    once per idle spell. A late tick is not made up (the next one is scheduled from now),
    so a stalled feed never bursts. An exception from ``source`` or the viewer is logged
    (once per run of failures) and the feed goes on.

    Args:
        viewer: the view to draw into.
        source: returns the latest snapshot or ``None``; called from the feed thread, so
            it must only read shared state (e.g. the latest telemetry frame).
        rate_hz: 10..60 Hz.
        idle_message: the label shown while ``source()`` returns ``None``.

    Attributes:
        updates: snapshots drawn so far.
        idle_updates: times the idle view was drawn.
        errors: ticks that raised.

    Raises:
        ConfigError: ``rate_hz`` outside 10..60 Hz (the message names ``viewer.rate_hz``).
    """

    def __init__(
        self,
        viewer: LegViewer,
        source: Callable[[], ViewSnapshot | None],
        rate_hz: float = 20.0,
        idle_message: str = DEFAULT_IDLE_MESSAGE,
    ) -> None:
        self.rate_hz = _check_rate(rate_hz)
        self._viewer = viewer
        self._source = source
        self._idle_message = idle_message
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.updates = 0
        self.idle_updates = 0
        self.errors = 0

    def start(self) -> ViewerFeed:
        """Start the thread; returns ``self``.

        Raises:
            RuntimeError: when already started.
        """
        if self._thread is not None:
            raise RuntimeError("ViewerFeed already started")
        self._thread = threading.Thread(target=self._run, name="exotutor-viewer-feed", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and wait up to ``timeout_s`` for it; idempotent."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    @property
    def running(self) -> bool:
        """Whether the feed thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        period_s = 1.0 / self.rate_hz
        idle = False
        failing = False
        next_s = time.monotonic()
        while not self._stop.is_set():
            try:
                snapshot = self._source()
                if snapshot is None:
                    if not idle:
                        self._viewer.show_idle(self._idle_message)
                        self.idle_updates += 1
                        idle = True
                else:
                    self._viewer.update(snapshot)
                    self.updates += 1
                    idle = False
                failing = False
            except Exception:
                self.errors += 1
                if not failing:
                    logger.exception("3D view feed: drawing a snapshot failed")
                failing = True
            next_s += period_s
            now_s = time.monotonic()
            if next_s < now_s:
                next_s = now_s
            self._stop.wait(next_s - now_s)

    def __enter__(self) -> ViewerFeed:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
