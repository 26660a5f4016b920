"""Shape families: how a category's chosen size becomes composite boxes in the object's own frame.

Object frame: origin at the centre of the footprint on the object's base, x across its width, y up,
z along its depth with the *front* facing +z (the side a person uses: a sofa's seat, a wardrobe's
doors). An object standing against a wall has its back (-z) on the wall.

Each builder takes the full size (w, h, d) and returns `Part`s; a part whose colour is None takes
the object's colour, the others use fixed accent colours (screens are black, mattresses white), so
the object's colour name stays true of its dominant surface.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

Vec3 = tuple[float, float, float]

# Accent colours (RGB in [0, 1]) for parts that do not take the object's colour.
BLACK: Vec3 = (0.06, 0.06, 0.07)
DARK_GREY: Vec3 = (0.25, 0.25, 0.27)
METAL: Vec3 = (0.62, 0.63, 0.66)
WHITE: Vec3 = (0.93, 0.93, 0.91)
LINEN: Vec3 = (0.90, 0.88, 0.82)
GLASS: Vec3 = (0.70, 0.82, 0.86)
FOLIAGE: Vec3 = (0.20, 0.48, 0.20)
FOLIAGE_DARK: Vec3 = (0.12, 0.36, 0.14)
SOIL: Vec3 = (0.30, 0.20, 0.12)
WOOD_DARK: Vec3 = (0.36, 0.23, 0.13)
SOOT: Vec3 = (0.10, 0.08, 0.07)
CANVAS: Vec3 = (0.55, 0.60, 0.72)
CREAM: Vec3 = (0.95, 0.92, 0.80)


@dataclass(frozen=True)
class Part:
    """One box in the object frame: centre, half extents, colour (None = the object's colour)."""

    center: Vec3
    half: Vec3
    color: Vec3 | None = None


Builder = Callable[[float, float, float], list[Part]]


def _box(x0: float, y0: float, z0: float, x1: float, y1: float, z1: float, color: Vec3 | None = None) -> Part:
    """A part from its min and max corners (easier to read than centre + half extents)."""
    return Part(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2), color)


def _legs(w: float, d: float, top_y: float, leg: float, color: Vec3 | None = None, inset: float = 0.0) -> list[Part]:
    """Four square legs under the corners of a w x d footprint, from the floor to top_y."""
    xs = (-w / 2 + inset, w / 2 - inset - leg)
    zs = (-d / 2 + inset, d / 2 - inset - leg)
    return [_box(x, 0.0, z, x + leg, top_y, z + leg, color) for x in xs for z in zs]


def table(w: float, h: float, d: float) -> list[Part]:
    """A top on four legs (dining, coffee, side tables)."""
    top = min(0.05, h * 0.12)
    leg = min(0.07, 0.12 * min(w, d))
    return [_box(-w / 2, h - top, -d / 2, w / 2, h, d / 2), *_legs(w, d, h - top, leg, inset=0.03)]


def desk(w: float, h: float, d: float) -> list[Part]:
    """A writing desk: top, two side panels and a drawer unit under one end."""
    top, panel = 0.04, 0.04
    return [
        _box(-w / 2, h - top, -d / 2, w / 2, h, d / 2),
        _box(-w / 2, 0.0, -d / 2, -w / 2 + panel, h - top, d / 2),
        _box(w / 2 - panel, 0.0, -d / 2, w / 2, h - top, d / 2),
        _box(w / 2 - panel - 0.4, 0.0, -d / 2 + 0.02, w / 2 - panel, h - top - 0.1, d / 2 - 0.02, WOOD_DARK),
    ]


def chair(w: float, h: float, d: float) -> list[Part]:
    """A seat on four legs with a backrest rising at the back (-z)."""
    seat_y, leg = min(0.46, h * 0.55), 0.04
    return [
        _box(-w / 2, seat_y - 0.05, -d / 2, w / 2, seat_y, d / 2),
        *_legs(w, d, seat_y - 0.05, leg, inset=0.01),
        _box(-w / 2, seat_y, -d / 2, w / 2, h, -d / 2 + 0.05),
    ]


def office_chair(w: float, h: float, d: float) -> list[Part]:
    """A five-star base (two crossed bars), a column, a seat and a tall back."""
    seat_y = 0.48
    return [
        _box(-w / 2, 0.0, -0.03, w / 2, 0.06, 0.03, BLACK),
        _box(-0.03, 0.0, -d / 2, 0.03, 0.06, d / 2, BLACK),
        _box(-0.03, 0.06, -0.03, 0.03, seat_y - 0.07, 0.03, METAL),
        _box(-w / 2 + 0.04, seat_y - 0.07, -d / 2 + 0.04, w / 2 - 0.04, seat_y, d / 2 - 0.04),
        _box(-w / 2 + 0.06, seat_y, -d / 2 + 0.04, w / 2 - 0.06, h, -d / 2 + 0.10),
    ]


def sofa(w: float, h: float, d: float) -> list[Part]:
    """A base with seat cushions, a back along -z and an arm at each end (sofas, armchairs)."""
    arm_w, back_d = min(0.2, w * 0.15), min(0.22, d * 0.25)
    seat_y, arm_h = 0.42, min(0.62, h * 0.75)
    return [
        _box(-w / 2, 0.0, -d / 2, w / 2, seat_y - 0.12, d / 2),
        _box(-w / 2 + arm_w, seat_y - 0.12, -d / 2 + back_d, w / 2 - arm_w, seat_y, d / 2 - 0.02),
        _box(-w / 2, seat_y - 0.12, -d / 2, w / 2, h, -d / 2 + back_d),
        _box(-w / 2, seat_y - 0.12, -d / 2 + back_d, -w / 2 + arm_w, arm_h, d / 2),
        _box(w / 2 - arm_w, seat_y - 0.12, -d / 2 + back_d, w / 2, arm_h, d / 2),
    ]


def bed(w: float, h: float, d: float) -> list[Part]:
    """A frame, a mattress, a headboard against the wall (-z) and two pillows."""
    frame_y, mattress_y, head_d = 0.28, 0.52, 0.08
    pillow_w = min(0.6, (w - 0.2) / 2)
    z_p = -d / 2 + head_d + 0.05
    return [
        _box(-w / 2, 0.0, -d / 2 + head_d, w / 2, frame_y, d / 2),
        _box(-w / 2 + 0.03, frame_y, -d / 2 + head_d, w / 2 - 0.03, mattress_y, d / 2 - 0.03, LINEN),
        _box(-w / 2, 0.0, -d / 2, w / 2, h, -d / 2 + head_d),
        _box(-w / 2 + 0.08, mattress_y, z_p, -w / 2 + 0.08 + pillow_w, mattress_y + 0.12, z_p + 0.35, WHITE),
        _box(w / 2 - 0.08 - pillow_w, mattress_y, z_p, w / 2 - 0.08, mattress_y + 0.12, z_p + 0.35, WHITE),
    ]


def cabinet(w: float, h: float, d: float, doors: int = 2, drawers: int = 0, top_color: Vec3 | None = None) -> list[Part]:
    """A body with door panels and/or drawer fronts on its front face, each with a small handle."""
    parts = [_box(-w / 2, 0.0, -d / 2, w / 2, h, d / 2 - 0.04)]
    if top_color is not None:
        parts.append(_box(-w / 2, h - 0.04, -d / 2, w / 2, h, d / 2, top_color))
    fronts: list[tuple[float, float, float, float]] = []  # x0, x1, y0, y1 of each front panel
    if drawers:
        dh = (h - 0.08) / drawers
        fronts += [(-w / 2 + 0.02, w / 2 - 0.02, 0.05 + i * dh, 0.05 + (i + 1) * dh - 0.02) for i in range(drawers)]
    elif doors:
        dw = (w - 0.04) / doors
        fronts += [(-w / 2 + 0.02 + i * dw, -w / 2 + 0.02 + (i + 1) * dw - 0.01, 0.05, h - 0.05) for i in range(doors)]
    for x0, x1, y0, y1 in fronts:
        parts.append(_box(x0, y0, d / 2 - 0.04, x1, y1, d / 2 - 0.02, WOOD_DARK if drawers else None))
        hx = (x0 + x1) / 2 if drawers else (x1 - 0.06 if x0 < 0 else x0 + 0.06)
        hy = (y0 + y1) / 2 if drawers else (y0 + y1) / 2
        parts.append(_box(hx - 0.04, hy - 0.015, d / 2 - 0.02, hx + 0.04, hy + 0.015, d / 2, METAL))
    return parts


def counter(w: float, h: float, d: float) -> list[Part]:
    """Base cabinets under a stone worktop that overhangs the front."""
    return [Part((p.center[0], p.center[1], p.center[2] - 0.01), p.half, p.color)
            for p in cabinet(w, h - 0.04, d - 0.02, doors=max(2, round(w / 0.5)))] + [
        _box(-w / 2, h - 0.04, -d / 2, w / 2, h, d / 2, (0.82, 0.82, 0.80))
    ]


def appliance(w: float, h: float, d: float, window: bool = False, top: bool = False, split: float = 0.0) -> list[Part]:
    """A box appliance: body, a front door (optionally split, e.g. a fridge's freezer), handles, window, hob."""
    f = d / 2 - 0.03  # front face of the body; doors and handles stand on it
    parts = [_box(-w / 2, 0.0, -d / 2, w / 2, h - (0.02 if top else 0.0), f)]
    if split:
        parts.append(_box(-w / 2 + 0.01, split * h + 0.01, f, w / 2 - 0.01, h - 0.01, f + 0.015))
        parts.append(_box(-w / 2 + 0.01, 0.02, f, w / 2 - 0.01, split * h - 0.01, f + 0.015))
        parts.append(_box(w / 2 - 0.08, split * h + 0.1, f + 0.015, w / 2 - 0.05, split * h + 0.5, d / 2, METAL))
        parts.append(_box(w / 2 - 0.08, split * h - 0.35, f + 0.015, w / 2 - 0.05, split * h - 0.08, d / 2, METAL))
    if window:
        r = min(w, h) * 0.28
        parts.append(_box(-r, h * 0.45 - r, f, r, h * 0.45 + r, f + 0.02, BLACK))
    if top:
        parts.append(_box(-w / 2, h - 0.02, -d / 2, w / 2, h, f, BLACK))
        parts.append(_box(-w / 2 + 0.05, h - 0.2, f, w / 2 - 0.05, h - 0.16, d / 2, METAL))
    return parts


def shelf(w: float, h: float, d: float, shelves: int = 4, books: bool = True) -> list[Part]:
    """Two sides, a back, a top, a bottom and evenly spaced shelves, optionally carrying book blocks."""
    t = 0.025
    parts = [
        _box(-w / 2, 0.0, -d / 2, -w / 2 + t, h, d / 2),
        _box(w / 2 - t, 0.0, -d / 2, w / 2, h, d / 2),
        _box(-w / 2, 0.0, -d / 2, w / 2, h, -d / 2 + 0.01),
        _box(-w / 2, h - t, -d / 2, w / 2, h, d / 2),
        _box(-w / 2, 0.0, -d / 2, w / 2, 0.06, d / 2),
    ]
    gap = (h - 0.06 - t) / shelves
    book_colors: tuple[Vec3, ...] = ((0.55, 0.12, 0.10), (0.12, 0.25, 0.50), (0.85, 0.75, 0.40), (0.15, 0.40, 0.22))
    for i in range(shelves):
        y = 0.06 + i * gap
        if i > 0:
            parts.append(_box(-w / 2 + t, y - t / 2, -d / 2, w / 2 - t, y + t / 2, d / 2))
        if books:
            bw = (w - 2 * t) * (0.35 + 0.1 * (i % 3))
            x0 = -w / 2 + t + (0.05 if i % 2 else (w - 2 * t - bw) * 0.6)
            parts.append(_box(x0, y + t / 2, -d / 2 + 0.02, x0 + bw, y + gap * 0.72, d / 2 - 0.04, book_colors[i % 4]))
    return parts


def lamp(w: float, h: float, d: float) -> list[Part]:
    """A base, a thin pole and a shade on top (floor and table lamps)."""
    shade_h = h * 0.28 if h > 1.0 else h * 0.42
    pole = max(0.02, w * 0.08)
    return [
        _box(-w * 0.35, 0.0, -d * 0.35, w * 0.35, 0.03, d * 0.35, DARK_GREY),
        _box(-pole / 2, 0.03, -pole / 2, pole / 2, h - shade_h, pole / 2, METAL),
        _box(-w / 2, h - shade_h, -d / 2, w / 2, h, d / 2),
    ]


def plant(w: float, h: float, d: float) -> list[Part]:
    """A pot (the object's colour) and three stacked, narrowing foliage blocks."""
    pot_h = min(0.4, h * 0.3)
    pw = min(w, d) * 0.6
    foliage_h = h - pot_h
    return [
        _box(-pw / 2, 0.0, -pw / 2, pw / 2, pot_h, pw / 2),
        _box(-pw / 2 + 0.02, pot_h - 0.02, -pw / 2 + 0.02, pw / 2 - 0.02, pot_h, pw / 2 - 0.02, SOIL),
        _box(-w / 2, pot_h, -d / 2, w / 2, pot_h + foliage_h * 0.45, d / 2, FOLIAGE),
        _box(-w * 0.38, pot_h + foliage_h * 0.45, -d * 0.38, w * 0.38, pot_h + foliage_h * 0.8, d * 0.38, FOLIAGE_DARK),
        _box(-w * 0.2, pot_h + foliage_h * 0.8, -d * 0.2, w * 0.2, h, d * 0.2, FOLIAGE),
    ]


def screen(w: float, h: float, d: float) -> list[Part]:
    """A foot, a neck and a thin screen panel (televisions, monitors)."""
    foot_h, panel_d = 0.02, min(0.05, d * 0.4)
    neck_h = h * 0.15
    return [
        _box(-w * 0.2, 0.0, -d / 2, w * 0.2, foot_h, d / 2, DARK_GREY),
        _box(-0.03, foot_h, -0.02, 0.03, foot_h + neck_h, 0.02, DARK_GREY),
        _box(-w / 2, foot_h + neck_h, -panel_d / 2, w / 2, h, panel_d / 2),
        _box(-w / 2 + 0.02, foot_h + neck_h + 0.02, panel_d / 2, w / 2 - 0.02, h - 0.02, panel_d / 2 + 0.005, BLACK),
    ]


def framed(w: float, h: float, d: float, inner: Vec3 = CANVAS) -> list[Part]:
    """A frame (the object's colour) around an inset panel: paintings, mirrors, clocks on a wall."""
    b = min(0.05, 0.12 * min(w, h))
    return [_box(-w / 2, 0.0, -d / 2, w / 2, h, d / 2 - 0.005),
            _box(-w / 2 + b, b, d / 2 - 0.005, w / 2 - b, h - b, d / 2, inner)]


def clock(w: float, h: float, d: float) -> list[Part]:
    """A round-ish clock face as a framed cream panel with two hands."""
    return framed(w, h, d - 0.01, CREAM) + [
        _box(-0.005, h / 2, d / 2 - 0.01, 0.005, h * 0.85, d / 2, BLACK),
        _box(0.0, h / 2 - 0.005, d / 2 - 0.01, w * 0.3, h / 2 + 0.005, d / 2, BLACK),
    ]


def toilet(w: float, h: float, d: float) -> list[Part]:
    """A cistern against the wall, a bowl in front of it and a seat lid."""
    tank_d = d * 0.3
    return [
        _box(-w / 2, 0.4, -d / 2, w / 2, h, -d / 2 + tank_d),
        _box(-w * 0.35, 0.0, -d / 2 + tank_d * 0.5, w * 0.35, 0.38, d / 2),
        _box(-w * 0.4, 0.38, -d / 2 + tank_d, w * 0.4, 0.42, d / 2),
    ]


def bathtub(w: float, h: float, d: float) -> list[Part]:
    """A base with four rim walls around a water-coloured basin floor."""
    t = 0.08
    return [
        _box(-w / 2, 0.0, -d / 2, w / 2, 0.15, d / 2),
        _box(-w / 2 + t, 0.15, -d / 2 + t, w / 2 - t, 0.18, d / 2 - t, GLASS),
        _box(-w / 2, 0.15, -d / 2, w / 2, h, -d / 2 + t),
        _box(-w / 2, 0.15, d / 2 - t, w / 2, h, d / 2),
        _box(-w / 2, 0.15, -d / 2 + t, -w / 2 + t, h, d / 2 - t),
        _box(w / 2 - t, 0.15, -d / 2 + t, w / 2, h, d / 2 - t),
    ]


def shower(w: float, h: float, d: float) -> list[Part]:
    """A tray, a glass front and side panel, and a pole with a head along the back wall."""
    return [
        _box(-w / 2, 0.0, -d / 2, w / 2, 0.08, d / 2),
        _box(-w / 2, 0.08, d / 2 - 0.02, w / 2 - 0.35, h, d / 2, GLASS),
        _box(w / 2 - 0.02, 0.08, -d / 2, w / 2, h, d / 2, GLASS),
        _box(-0.02, 0.9, -d / 2, 0.02, h - 0.1, -d / 2 + 0.04, METAL),
        _box(-0.08, h - 0.14, -d / 2, 0.08, h - 0.1, -d / 2 + 0.2, METAL),
    ]


def sink(w: float, h: float, d: float) -> list[Part]:
    """A vanity cabinet, a basin set into its top and a faucet at the back."""
    top = h - 0.2  # worktop height; the faucet rises above it to the full height
    return cabinet(w, top - 0.06, d, doors=2) + [
        _box(-w / 2, top - 0.06, -d / 2, w / 2, top, d / 2, WHITE),
        _box(-w * 0.3, top - 0.01, -d * 0.25, w * 0.3, top + 0.005, d * 0.35, GLASS),
        _box(-0.02, top, -d / 2 + 0.04, 0.02, h, -d / 2 + 0.18, METAL),
    ]


def piano(w: float, h: float, d: float) -> list[Part]:
    """An upright piano: a tall body at the back, a key bed with white keys, two front legs."""
    body_d = d * 0.55
    return [
        _box(-w / 2, 0.0, -d / 2, w / 2, h, -d / 2 + body_d),
        _box(-w / 2, 0.62, -d / 2 + body_d, w / 2, 0.72, d / 2),
        _box(-w / 2 + 0.06, 0.72, -d / 2 + body_d, w / 2 - 0.06, 0.74, d / 2 - 0.02, WHITE),
        _box(-w / 2, 0.0, d / 2 - 0.06, -w / 2 + 0.06, 0.62, d / 2),
        _box(w / 2 - 0.06, 0.0, d / 2 - 0.06, w / 2, 0.62, d / 2),
    ]


def fireplace(w: float, h: float, d: float) -> list[Part]:
    """A hearth, two side columns, a lintel and a mantel shelf around a dark firebox."""
    col = w * 0.2
    return [
        _box(-w / 2, 0.0, -d / 2, w / 2, 0.08, d / 2),
        _box(-w / 2, 0.08, -d / 2, -w / 2 + col, h - 0.08, d / 2 - 0.05),
        _box(w / 2 - col, 0.08, -d / 2, w / 2, h - 0.08, d / 2 - 0.05),
        _box(-w / 2 + col, h * 0.7, -d / 2, w / 2 - col, h - 0.08, d / 2 - 0.05),
        _box(-w / 2 + col, 0.08, -d / 2, w / 2 - col, h * 0.7, -d / 2 + 0.1, SOOT),
        _box(-w / 2, h - 0.08, -d / 2, w / 2, h, d / 2),
    ]


def bench(w: float, h: float, d: float) -> list[Part]:
    """A slatted seat on two panel legs."""
    return [
        _box(-w / 2, h - 0.05, -d / 2, w / 2, h, d / 2),
        _box(-w / 2 + 0.05, 0.0, -d / 2 + 0.03, -w / 2 + 0.09, h - 0.05, d / 2 - 0.03),
        _box(w / 2 - 0.09, 0.0, -d / 2 + 0.03, w / 2 - 0.05, h - 0.05, d / 2 - 0.03),
    ]


def ottoman(w: float, h: float, d: float) -> list[Part]:
    """An upholstered block on four short feet."""
    return [_box(-w / 2, 0.06, -d / 2, w / 2, h, d / 2), *_legs(w, d, 0.06, 0.04, WOOD_DARK, inset=0.03)]


def bin_(w: float, h: float, d: float, rim: Vec3 | None = DARK_GREY) -> list[Part]:
    """A container body with a rim or lid (trash cans, laundry baskets, umbrella stands, vases)."""
    return [_box(-w / 2 + 0.01, 0.0, -d / 2 + 0.01, w / 2 - 0.01, h * 0.93, d / 2 - 0.01),
            _box(-w / 2, h * 0.93, -d / 2, w / 2, h, d / 2, rim)]


def vase(w: float, h: float, d: float) -> list[Part]:
    """A body and a narrower neck."""
    return [_box(-w / 2, 0.0, -d / 2, w / 2, h * 0.65, d / 2), _box(-w * 0.3, h * 0.65, -d * 0.3, w * 0.3, h, d * 0.3)]


def coat_rack(w: float, h: float, d: float) -> list[Part]:
    """A cross base, a pole and a hook bar near the top."""
    return [
        _box(-w / 2, 0.0, -0.03, w / 2, 0.04, 0.03),
        _box(-0.03, 0.0, -d / 2, 0.03, 0.04, d / 2),
        _box(-0.025, 0.04, -0.025, 0.025, h, 0.025),
        _box(-w * 0.4, h - 0.2, -0.02, w * 0.4, h - 0.16, 0.02, METAL),
    ]


def laptop(w: float, h: float, d: float) -> list[Part]:
    """A base with a black keyboard and a raised lid at the back."""
    return [_box(-w / 2, 0.0, -d / 2, w / 2, 0.02, d / 2), _box(-w / 2 + 0.02, 0.02, -d / 4, w / 2 - 0.02, 0.025, d / 2 - 0.02, BLACK),
            _box(-w / 2, 0.02, -d / 2, w / 2, h, -d / 2 + 0.015)]


def block(w: float, h: float, d: float) -> list[Part]:
    """A single box (printers, speakers, radiators)."""
    return [_box(-w / 2, 0.0, -d / 2, w / 2, h, d / 2 - 0.005), _box(-w * 0.3, h * 0.6, d / 2 - 0.005, w * 0.3, h * 0.8, d / 2, DARK_GREY)]


def towel_rack(w: float, h: float, d: float) -> list[Part]:
    """Two wall brackets, a rail and a towel (the object's colour) hanging from it."""
    return [
        _box(-w / 2, h - 0.06, -d / 2, -w / 2 + 0.03, h, d / 2, METAL),
        _box(w / 2 - 0.03, h - 0.06, -d / 2, w / 2, h, d / 2, METAL),
        _box(-w / 2, h - 0.05, d / 2 - 0.03, w / 2, h - 0.03, d / 2, METAL),
        _box(-w / 2 + 0.06, 0.0, d / 2 - 0.05, w / 2 - 0.06, h - 0.03, d / 2 - 0.01),
    ]
