"""The camera, shading and scene geometry that both renderers share, and the camera's inverse.

The camera is a pinhole at (x, y + camera_height, z) of the agent's base, yawed by the heading (looking
along -z at heading 0, forward = (-sin h, 0, -cos h)), with no pitch. The horizontal field of view is
`hfov_deg`; the vertical one follows from the aspect ratio so pixels are square. Pixel (row j,
column i) samples the ray through its centre (i + 0.5, j + 0.5), row 0 at the top.

Shading is Lambertian under one fixed directional light, identical in both renderers:
colour x (AMBIENT + DIFFUSE * max(0, n . LIGHT_DIR)), with n the outward normal of the face hit.

The inverse, `backproject`, lifts depth pixels back to world points through the same pinhole (square
pixels, centres at i + 0.5, z-depth along the optical axis): the agents' occupancy maps are built with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navmem.errors import NavmemError
from navmem.scene.house import House
from navmem.sim.base import AgentState, SimConfig

NEAR = 0.01  # metres along the optical axis; nearer surfaces are clipped
AMBIENT = 0.45
DIFFUSE = 0.55
# From above and slightly off-axis, so walls facing different ways get different shades.
_LIGHT = np.array([0.35, 0.8, 0.48])
LIGHT_DIR: np.ndarray = _LIGHT / np.linalg.norm(_LIGHT)

Frame = tuple[np.ndarray, np.ndarray, np.ndarray]


class RendererUnavailableError(NavmemError):
    """A renderer cannot start here (no EGL device, no moderngl); `make_renderer` may fall back."""


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics shared by both renderers."""

    width: int
    height: int
    tan_half_hfov: float
    tan_half_vfov: float
    height_m: float  # camera height above the agent's base
    max_depth: float

    @staticmethod
    def from_config(config: SimConfig) -> Camera:
        """The camera a `SimConfig` describes; NavmemError for impossible sizes or fields of view."""
        if config.width < 1 or config.height < 1:
            raise NavmemError(f"image size {config.width}x{config.height} must be at least 1x1")
        if not 0.0 < config.hfov_deg < 180.0:
            raise NavmemError(f"hfov_deg {config.hfov_deg} must lie strictly between 0 and 180")
        if not config.max_depth > NEAR:
            raise NavmemError(f"max_depth {config.max_depth} must exceed the near plane {NEAR} m")
        tan_h = math.tan(math.radians(config.hfov_deg) / 2.0)
        return Camera(
            width=config.width,
            height=config.height,
            tan_half_hfov=tan_h,
            tan_half_vfov=tan_h * config.height / config.width,
            height_m=config.camera_height,
            max_depth=config.max_depth,
        )

    def column_x(self) -> np.ndarray:
        """Camera-frame x of each column's ray at unit z-depth (right positive), shape (W,)."""
        i = np.arange(self.width, dtype=np.float64)
        return (2.0 * (i + 0.5) / self.width - 1.0) * self.tan_half_hfov

    def row_y(self) -> np.ndarray:
        """Camera-frame y of each row's ray at unit z-depth (up positive, row 0 at the top), shape (H,)."""
        j = np.arange(self.height, dtype=np.float64)
        return (1.0 - 2.0 * (j + 0.5) / self.height) * self.tan_half_vfov


def camera_axes(state: AgentState) -> tuple[np.ndarray, np.ndarray]:
    """(forward, right) unit vectors in the world for the agent's heading; up is +y."""
    h = float(state.heading)
    forward = np.array([-math.sin(h), 0.0, -math.cos(h)])
    right = np.array([math.cos(h), 0.0, -math.sin(h)])
    return forward, right


@dataclass(frozen=True)
class BoxArrays:
    """Every box of a house as flat arrays (one row per box), the form both renderers consume."""

    center: np.ndarray  # (N, 3) float64
    half: np.ndarray  # (N, 3) float64
    yaw: np.ndarray  # (N,) float64
    color: np.ndarray  # (N, 3) float64 in [0, 1]
    instance_id: np.ndarray  # (N,) int32

    @property
    def count(self) -> int:
        """Number of boxes."""
        return int(self.yaw.shape[0])


def house_boxes(house: House) -> BoxArrays:
    """Flatten the house's objects into `BoxArrays`; NavmemError on a degenerate box or bad colour."""
    rows = [(obj.instance_id, box) for obj in house.objects for box in obj.parts]
    n = len(rows)
    center = np.array([b.center for _, b in rows], dtype=np.float64).reshape(n, 3)
    half = np.array([b.half_extents for _, b in rows], dtype=np.float64).reshape(n, 3)
    yaw = np.array([b.yaw for _, b in rows], dtype=np.float64).reshape(n)
    color = np.array([b.color for _, b in rows], dtype=np.float64).reshape(n, 3)
    ids = np.array([i for i, _ in rows], dtype=np.int32).reshape(n)
    if n and not np.all(half > 0.0):
        bad = rows[int(np.argmin(half.min(axis=1)))]
        raise NavmemError(f"house {house.scene_id}: object {bad[0]} has a box with non-positive half extents")
    if n and not (np.all(color >= 0.0) and np.all(color <= 1.0)):
        bad = rows[int(np.argmax(np.abs(color - 0.5).max(axis=1)))]
        raise NavmemError(f"house {house.scene_id}: object {bad[0]} has a box colour outside [0, 1]")
    if n and ids.min() < 0:
        raise NavmemError(f"house {house.scene_id}: instance ids must be >= 0 (-1 means 'nothing')")
    return BoxArrays(center, half, yaw, color, ids)


class ConeCuller:
    """Which boxes can appear in the image: a conservative test of each box's bounding circle in
    the floor plane against the horizontal view wedge (the camera never pitches, so the vertical
    field of view culls nothing a horizontal test would keep)."""

    def __init__(self, boxes: BoxArrays, camera: Camera) -> None:
        """Precompute footprint centres and bounding radii."""
        self._cx = boxes.center[:, 0].copy()
        self._cz = boxes.center[:, 2].copy()
        self._tan = camera.tan_half_hfov
        # distance to a wedge edge is measured along its normal (1, -tan)/sqrt(1 + tan^2)
        self._reach = np.hypot(boxes.half[:, 0], boxes.half[:, 2]) * math.hypot(1.0, camera.tan_half_hfov)

    def visible(self, state: AgentState) -> tuple[np.ndarray, np.ndarray]:
        """(indices of boxes that may be seen, their distance ahead along the optical axis)."""
        forward, right = camera_axes(state)
        dx = self._cx - float(state.position[0])
        dz = self._cz - float(state.position[2])
        ahead = dx * forward[0] + dz * forward[2]
        side = dx * right[0] + dz * right[2]
        lim = self._reach + self._tan * ahead
        idx = np.nonzero((side <= lim) & (-side <= lim))[0]
        return idx, ahead[idx]


def scene_far(house: House, config: SimConfig) -> float:
    """A far limit beyond every surface of the house, and at least max_depth, for both renderers."""
    x0, z0, x1, z1 = house.bounds
    diag = math.sqrt((x1 - x0) ** 2 + (z1 - z0) ** 2 + (house.wall_height + config.camera_height) ** 2)
    return max(config.max_depth, diag) * 1.5 + 1.0


def shade(normals: np.ndarray) -> np.ndarray:
    """Lambert factor AMBIENT + DIFFUSE * max(0, n . L) for outward unit normals (..., 3)."""
    return AMBIENT + DIFFUSE * np.maximum(0.0, normals @ LIGHT_DIR)


def egl_context(cam: Camera):  # noqa: ANN201 - a moderngl.Context
    """A standalone moderngl context on EGL for a renderer of `cam`'s size; RendererUnavailableError if none.

    llvmpipe's rasteriser threads cost more in hand-offs than they save on frames this small
    (measured 128x128: ~1.6x faster single-threaded); the user's own setting always wins, and GPU
    drivers ignore the variable. Mesa reads it when the first context is created.
    """
    import os

    try:
        import moderngl
    except ImportError as exc:
        raise RendererUnavailableError(f"moderngl is not installed ({exc})") from exc
    if cam.width * cam.height <= 256 * 256:
        os.environ.setdefault("LP_NUM_THREADS", "0")
    try:
        return moderngl.create_standalone_context(backend="egl")
    except Exception as exc:  # moderngl raises a bare Exception when no EGL display/device exists
        raise RendererUnavailableError(
            f"cannot create an EGL OpenGL context ({exc}); install libegl1 libegl-mesa0 libgl1-mesa-dri"
        ) from exc


def camera_focal(config: SimConfig) -> float:
    """Focal length in pixels (square pixels: the vertical FOV follows from the aspect ratio)."""
    return (config.width / 2.0) / math.tan(math.radians(config.hfov_deg) / 2.0)


def backproject(depth: np.ndarray, state: AgentState, config: SimConfig, stride: int = 1) -> np.ndarray:
    """World points (N, 3) of the depth pixels (every `stride`-th row and column), row-major order.

    Heights are world y: the agent's floor (its base y) plus the camera height plus the ray's rise,
    so the map works on any floor, not only one at y = 0.
    """
    h, w = depth.shape
    f = camera_focal(config)
    rows = np.arange(0, h, stride)
    cols = np.arange(0, w, stride)
    d = depth[np.ix_(rows, cols)].astype(np.float64)
    xn = (cols + 0.5 - w / 2.0) / f  # right, per unit depth
    yn = -(rows + 0.5 - h / 2.0) / f  # up, per unit depth
    fwd = np.array([-math.sin(state.heading), 0.0, -math.cos(state.heading)])
    right = np.array([math.cos(state.heading), 0.0, -math.sin(state.heading)])
    px, py, pz = state.position
    cam = np.array([px, py + config.camera_height, pz])
    lateral = d * xn[None, :]
    up = d * yn[:, None]
    pts = cam + d[..., None] * fwd + lateral[..., None] * right
    pts[..., 1] = py + config.camera_height + up
    return pts.reshape(-1, 3)
