"""Top-down maps: image size, path and marker pixels, room tints and the navigable overlay."""

from __future__ import annotations

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.scene.house import House
from navmem.scene.topdown import MARGIN, ROOM_TINT, render_topdown, world_to_pixel


def test_shape_follows_the_house_bounds(small_house: House) -> None:
    x0, z0, x1, z1 = small_house.bounds
    for ppm in (20, 40):
        img = render_topdown(small_house, px_per_m=ppm)
        assert img.dtype == np.uint8 and img.shape[2] == 3
        assert img.shape[0] == int(np.ceil((z1 - z0 + 2 * MARGIN) * ppm))
        assert img.shape[1] == int(np.ceil((x1 - x0 + 2 * MARGIN) * ppm))


def test_world_to_pixel_maps_corners(small_house: House) -> None:
    x0, z0, x1, z1 = small_house.bounds
    assert world_to_pixel(small_house, (x0, 5.0, z0), 40) == pytest.approx((MARGIN * 40, MARGIN * 40))
    assert world_to_pixel(small_house, (x1, 0.0, z1), 10) == pytest.approx(((x1 - x0 + MARGIN) * 10, (z1 - z0 + MARGIN) * 10))


def test_drawn_path_has_the_path_colour(small_house: House) -> None:
    room = small_house.rooms[0]
    x0, z0, x1, z1 = room.bounds
    pts = [(x0 + 0.5, 0.0, z0 + 0.5), (x1 - 0.5, 0.0, z1 - 0.5)]
    color = (0, 255, 0)
    img = render_topdown(small_house, paths=[(pts, color, 3)], px_per_m=40)
    base = render_topdown(small_house, px_per_m=40)
    for t in np.linspace(0.0, 1.0, 25):  # sample along the segment, independently of Pillow
        x = pts[0][0] + t * (pts[1][0] - pts[0][0])
        z = pts[0][2] + t * (pts[1][2] - pts[0][2])
        c, r = world_to_pixel(small_house, (x, 0.0, z), 40)
        assert tuple(img[int(r), int(c)]) == color
    changed = np.any(img != base, axis=2)
    assert (img[changed] == color).all()  # nothing but the path changed


def test_markers_and_room_tint(small_house: House) -> None:
    room = small_house.rooms[0]
    x0, z0, x1, z1 = room.bounds
    p = ((x0 + x1) / 2, 0.0, (z0 + z1) / 2)
    img = render_topdown(small_house, markers=[(p, (255, 0, 0), 6, "square")], px_per_m=40)
    c, r = world_to_pixel(small_house, p, 40)
    assert tuple(img[int(r), int(c)]) == (255, 0, 0)
    assert tuple(img[int(r) + 3, int(c) - 3]) == (255, 0, 0)
    # somewhere in a room (not under furniture) shows the room kind's tint
    tints = {tuple(v) for v in ROOM_TINT.values()}
    flat = {tuple(v) for v in img.reshape(-1, 3)[::7]}
    assert tints & flat
    with pytest.raises(NavmemError, match="unknown marker shape 'star'"):
        render_topdown(small_house, markers=[(p, (255, 0, 0), 6, "star")])


def test_navigable_overlay_changes_only_marked_cells(small_house: House) -> None:
    x0, z0, x1, z1 = small_house.bounds
    cell = 0.25
    mask = np.zeros((int(np.ceil((z1 - z0) / cell)), int(np.ceil((x1 - x0) / cell))), dtype=bool)
    half = mask.shape[1] // 2
    mask[:, :half] = True  # the western half of the house: x < x0 + half * cell
    a = render_topdown(small_house, px_per_m=40, navigable=(mask, (x0, z0), cell))
    b = render_topdown(small_house, px_per_m=40)
    diff = np.any(a != b, axis=2)
    assert diff.sum() > 0.1 * diff.size  # a large part of the floor got tinted
    rows, cols = np.nonzero(diff)
    lo = world_to_pixel(small_house, (x0, 0, z0), 40)
    hi = world_to_pixel(small_house, (x0 + half * cell, 0, z1), 40)
    assert cols.min() >= lo[0] - 1 and cols.max() <= hi[0] + 1 and rows.min() >= lo[1] - 1 and rows.max() <= hi[1] + 1
