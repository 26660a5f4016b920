"""Top-down maps of a house: floors tinted by room kind, walls, doorways, furniture, paths, markers.

The image looks down the -y axis with +x to the right and +z down, so "up" in the picture is the
direction the agent faces at heading 0 (-z). Pixel (col, row) of a world point is
((x - x0 + MARGIN) * px_per_m, (z - z0 + MARGIN) * px_per_m) with (x0, z0) the house's min corner.
Drawing uses Pillow's ImageDraw (fast polygons and lines), not matplotlib.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from navmem.errors import NavmemError
from navmem.scene.house import Box, House

MARGIN = 0.3  # metres of background around the house
BACKGROUND = (40, 42, 46)
WALL = (30, 30, 32)
DOOR = (196, 150, 90)
ROOM_TINT: dict[str, tuple[int, int, int]] = {
    "living room": (236, 222, 196),
    "kitchen": (214, 230, 222),
    "bedroom": (226, 214, 232),
    "bathroom": (204, 224, 240),
    "dining room": (240, 226, 206),
    "office": (222, 226, 206),
    "hallway": (226, 226, 226),
}
Color = tuple[int, int, int]
Path = tuple[Sequence[Sequence[float]], Color, int]  # points (x, y, z), colour, width in pixels
Marker = tuple[Sequence[float], Color, int, str]  # point, colour, radius in pixels, shape
MARKER_SHAPES = ("circle", "square", "triangle", "cross")


def world_to_pixel(house: House, xyz: Sequence[float], px_per_m: float = 40) -> tuple[float, float]:
    """Image (col, row) of a world point; y is ignored."""
    return ((float(xyz[0]) - house.bounds[0] + MARGIN) * px_per_m, (float(xyz[2]) - house.bounds[1] + MARGIN) * px_per_m)


def image_size(house: House, px_per_m: float = 40) -> tuple[int, int]:
    """(height, width) in pixels of the map of this house."""
    x0, z0, x1, z1 = house.bounds
    return int(math.ceil((z1 - z0 + 2 * MARGIN) * px_per_m)), int(math.ceil((x1 - x0 + 2 * MARGIN) * px_per_m))


def _footprint(house: House, box: Box, ppm: float) -> list[tuple[float, float]]:
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    hx, hz = box.half_extents[0], box.half_extents[2]
    pts = []
    for sx, sz in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        lx, lz = sx * hx, sz * hz
        pts.append(world_to_pixel(house, (box.center[0] + c * lx + s * lz, 0.0, box.center[2] - s * lx + c * lz), ppm))
    return pts


def _rgb(color: Sequence[float]) -> Color:
    return tuple(int(round(255 * min(1.0, max(0.0, float(v))))) for v in color)  # type: ignore[return-value]


def render_topdown(house: House, *, paths: Sequence[Path] = (), markers: Sequence[Marker] = (), px_per_m: float = 40,
                   navigable: tuple[np.ndarray, tuple[float, float], float] | None = None,
                   labels: bool = False) -> np.ndarray:
    """The map as an (H, W, 3) uint8 array.

    `navigable`, if given, is (mask, (x0, z0), cell): a boolean grid (rows = z, cols = x) whose cell
    (0, 0) has its min corner at (x0, z0); navigable cells are tinted green under the furniture.
    """
    if px_per_m <= 0:
        raise NavmemError(f"px_per_m must be positive, got {px_per_m}")
    h, w = image_size(house, px_per_m)
    img = Image.new("RGB", (w, h), BACKGROUND)
    draw = ImageDraw.Draw(img)
    ppm = px_per_m
    for room in house.rooms:
        x0, z0, x1, z1 = room.bounds
        (c0, r0), (c1, r1) = world_to_pixel(house, (x0, 0, z0), ppm), world_to_pixel(house, (x1, 0, z1), ppm)
        draw.rectangle((c0, r0, c1, r1), fill=ROOM_TINT.get(room.kind, (220, 220, 220)))
    if navigable is not None:
        img = _overlay_navigable(house, img, navigable, ppm)
        draw = ImageDraw.Draw(img)
    furniture = [o for o in house.objects if not o.is_structural]
    boxes = [b for o in furniture for b in o.parts]
    # lower parts first, so a table top covers its legs and a monitor shows on its desk
    for box in sorted(boxes, key=lambda b: b.center[1] + b.half_extents[1]):
        fill = _rgb(box.color)
        outline = tuple(int(v * 0.55) for v in fill)
        draw.polygon(_footprint(house, box, ppm), fill=fill, outline=outline)
    for obj in house.objects:
        if obj.category == "wall":
            for box in obj.parts:
                draw.polygon(_footprint(house, box, ppm), fill=WALL)
        elif obj.category == "door":
            for box in obj.parts:
                draw.polygon(_footprint(house, box, ppm), fill=DOOR)
    if labels:
        for room in house.rooms:
            x0, z0, x1, z1 = room.bounds
            col, row = world_to_pixel(house, ((x0 + x1) / 2, 0, (z0 + z1) / 2), ppm)
            draw.text((col, row), room.kind, fill=(20, 20, 20), anchor="mm")
    _draw_paths_and_markers(draw, lambda p: world_to_pixel(house, p, ppm), paths, markers)
    return np.asarray(img, dtype=np.uint8).copy()


def _draw_paths_and_markers(draw: ImageDraw.ImageDraw, to_pixel: Any, paths: Sequence[Path],
                            markers: Sequence[Marker]) -> None:
    for points, color, width in paths:
        pts = [to_pixel(p) for p in points]
        if len(pts) == 1:
            pts = pts * 2
        if pts:
            draw.line(pts, fill=tuple(color), width=int(width), joint="curve")
    for point, color, radius, shape in markers:
        _marker(draw, to_pixel(point), tuple(color), int(radius), shape)


def draw_overlays(image: np.ndarray, to_pixel: Any, paths: Sequence[Path] = (),
                  markers: Sequence[Marker] = ()) -> np.ndarray:
    """`image` with `paths` and `markers` drawn as `render_topdown` draws them; `to_pixel(x, z)` -> (col, row)."""
    img = Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8))
    _draw_paths_and_markers(ImageDraw.Draw(img), lambda p: to_pixel(float(p[0]), float(p[2])), paths, markers)
    return np.asarray(img, dtype=np.uint8).copy()


def _overlay_navigable(house: House, img: Image.Image, navigable: tuple[np.ndarray, tuple[float, float], float],
                       ppm: float) -> Image.Image:
    mask, (gx0, gz0), cell = navigable
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise NavmemError(f"navigable mask must be 2-D (rows = z, cols = x), got shape {mask.shape}")
    arr = np.asarray(img).copy()
    h, w = arr.shape[:2]
    cols = (np.arange(w) + 0.5) / ppm - MARGIN + house.bounds[0]
    rows = (np.arange(h) + 0.5) / ppm - MARGIN + house.bounds[1]
    ci = np.floor((cols - gx0) / cell).astype(int)
    ri = np.floor((rows - gz0) / cell).astype(int)
    ok_c = (ci >= 0) & (ci < mask.shape[1])
    ok_r = (ri >= 0) & (ri < mask.shape[0])
    sel = np.zeros((h, w), dtype=bool)
    sub = mask[np.clip(ri, 0, mask.shape[0] - 1)][:, np.clip(ci, 0, mask.shape[1] - 1)]
    sel[np.ix_(ok_r, ok_c)] = sub[np.ix_(ok_r, ok_c)]
    arr[sel] = (0.6 * arr[sel] + 0.4 * np.array((120, 200, 120))).astype(np.uint8)
    return Image.fromarray(arr)


def _marker(draw: ImageDraw.ImageDraw, at: tuple[float, float], color: Color, r: int, shape: str) -> None:
    c, rr = at
    if shape == "circle":
        draw.ellipse((c - r, rr - r, c + r, rr + r), fill=color, outline=(0, 0, 0))
    elif shape == "square":
        draw.rectangle((c - r, rr - r, c + r, rr + r), fill=color, outline=(0, 0, 0))
    elif shape == "triangle":
        draw.polygon([(c, rr - r), (c + r, rr + r), (c - r, rr + r)], fill=color, outline=(0, 0, 0))
    elif shape == "cross":
        draw.line([(c - r, rr - r), (c + r, rr + r)], fill=color, width=max(2, r // 3))
        draw.line([(c - r, rr + r), (c + r, rr - r)], fill=color, width=max(2, r // 3))
    else:
        raise NavmemError(f"unknown marker shape {shape!r}; expected one of {', '.join(MARKER_SHAPES)}")
