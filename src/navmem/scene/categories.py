"""Object categories: parts, size ranges, room kinds, placement, colours and materials.

Category names are lowercase English with spaces ("coffee table") because instructions name them
("move to the coffee table"). Sizes are full extents (width x, height y, depth z) in metres in the
object's own frame, whose front faces +z (see `navmem.scene.parts`).

Placement says where the generator puts an object:
- "wall": standing on the floor with its back against a wall, facing into the room;
- "free": standing on the floor away from walls (walkable all around);
- "on_wall": hung on a wall at `mount_height` (its bottom edge), e.g. paintings;
- "on_surface": standing on the top of one of its `hosts` (a monitor on a desk).

`build_parts` turns a chosen size, position and yaw into world-frame `Box`es. Yaw is the rotation
about +y with the same sense as the agent's heading: a local point (x, z) maps to world
(cos·x + sin·z, −sin·x + cos·z), so yaw 0 keeps the object's front facing +z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

from navmem.errors import NavmemError
from navmem.scene import parts as P
from navmem.scene.house import Box

Vec3 = tuple[float, float, float]

ROOM_KINDS = ("living room", "kitchen", "bedroom", "bathroom", "dining room", "office", "hallway")

PLACEMENTS = ("wall", "free", "on_wall", "on_surface")

# Colour names an instruction may use, with the RGB (in [0, 1]) the renderer shows.
COLORS: dict[str, Vec3] = {
    "white": (0.92, 0.92, 0.90),
    "black": (0.08, 0.08, 0.09),
    "grey": (0.52, 0.53, 0.55),
    "light grey": (0.76, 0.77, 0.78),
    "dark grey": (0.28, 0.29, 0.31),
    "beige": (0.84, 0.76, 0.62),
    "cream": (0.94, 0.90, 0.78),
    "brown": (0.47, 0.31, 0.18),
    "dark brown": (0.30, 0.19, 0.11),
    "light brown": (0.70, 0.53, 0.34),
    "red": (0.72, 0.14, 0.12),
    "burgundy": (0.45, 0.08, 0.15),
    "orange": (0.90, 0.50, 0.15),
    "yellow": (0.93, 0.80, 0.25),
    "green": (0.22, 0.52, 0.28),
    "olive": (0.45, 0.46, 0.20),
    "sage": (0.66, 0.74, 0.62),
    "teal": (0.10, 0.50, 0.52),
    "blue": (0.18, 0.35, 0.72),
    "navy": (0.10, 0.14, 0.35),
    "light blue": (0.62, 0.76, 0.90),
    "purple": (0.45, 0.25, 0.55),
    "pink": (0.90, 0.62, 0.70),
    "silver": (0.75, 0.76, 0.78),
    "gold": (0.80, 0.65, 0.25),
    "terracotta": (0.74, 0.38, 0.24),
}

MATERIALS = (
    "wood", "oak", "walnut", "pine", "fabric", "velvet", "leather", "metal", "steel", "plastic",
    "ceramic", "porcelain", "glass", "marble", "stone", "brick", "wicker", "clay", "canvas", "plaster", "tile",
)

WOODS = ("brown", "dark brown", "light brown", "white", "black")
FABRICS = ("grey", "dark grey", "beige", "cream", "navy", "blue", "green", "olive", "teal", "red", "burgundy", "brown")


@dataclass(frozen=True)
class CategorySpec:
    """Everything the generator and the instruction writers need to know about one category."""

    name: str
    builder: P.Builder
    size_min: Vec3  # (width, height, depth) in metres
    size_max: Vec3
    rooms: tuple[str, ...]
    placement: str
    colors: tuple[str, ...]
    materials: tuple[str, ...]
    mount_height: tuple[float, float] = (0.0, 0.0)  # on_wall: range of the bottom edge's height
    hosts: tuple[str, ...] = ()  # on_surface: categories it may stand on


def _spec(name: str, builder: P.Builder, lo: Vec3, hi: Vec3, rooms: tuple[str, ...], placement: str,
          colors: tuple[str, ...], materials: tuple[str, ...], **kw: object) -> CategorySpec:
    return CategorySpec(name, builder, lo, hi, rooms, placement, colors, materials, **kw)  # type: ignore[arg-type]


LR, KI, BE, BA, DI, OF, HA = ROOM_KINDS
_SPECS = [
    # living room
    _spec("sofa", P.sofa, (1.6, 0.8, 0.85), (2.3, 0.95, 1.0), (LR,), "wall", FABRICS, ("fabric", "leather", "velvet")),
    _spec("armchair", P.sofa, (0.75, 0.8, 0.75), (0.95, 1.0, 0.9), (LR, BE, OF), "free", FABRICS, ("fabric", "leather", "velvet")),
    _spec("coffee table", P.table, (0.9, 0.38, 0.5), (1.3, 0.48, 0.75), (LR,), "free", WOODS, ("wood", "oak", "walnut", "glass", "marble")),
    _spec("side table", P.table, (0.4, 0.5, 0.4), (0.6, 0.65, 0.6), (LR, BE, HA), "wall", WOODS, ("wood", "oak", "metal")),
    _spec("tv stand", partial(P.cabinet, doors=3), (1.2, 0.45, 0.4), (1.8, 0.6, 0.5), (LR, BE), "wall", WOODS, ("wood", "oak", "walnut")),
    _spec("tv", P.screen, (0.9, 0.55, 0.2), (1.3, 0.85, 0.25), (LR, BE), "on_surface", ("black", "silver", "dark grey"), ("plastic", "metal"), hosts=("tv stand",)),
    _spec("bookshelf", P.shelf, (0.8, 1.6, 0.3), (1.2, 2.1, 0.4), (LR, OF, BE), "wall", WOODS, ("wood", "oak", "pine", "walnut")),
    _spec("lamp", P.lamp, (0.35, 1.5, 0.35), (0.5, 1.8, 0.5), (LR, BE, OF, DI), "wall", ("white", "cream", "beige", "black", "gold"), ("fabric", "metal")),
    _spec("plant", P.plant, (0.4, 0.8, 0.4), (0.7, 1.6, 0.7), (LR, OF, HA, DI, BE, KI, BA), "wall", ("terracotta", "white", "grey", "black"), ("clay", "ceramic", "plastic")),
    _spec("fireplace", P.fireplace, (1.2, 1.0, 0.35), (1.6, 1.2, 0.45), (LR,), "wall", ("white", "grey", "red", "beige"), ("stone", "brick", "marble")),
    _spec("piano", P.piano, (1.4, 1.1, 0.55), (1.55, 1.3, 0.65), (LR,), "wall", ("black", "brown", "white"), ("wood",)),
    _spec("ottoman", P.ottoman, (0.5, 0.4, 0.5), (0.8, 0.48, 0.6), (LR, BE), "free", FABRICS, ("fabric", "leather", "velvet")),
    _spec("speaker", P.block, (0.25, 0.8, 0.25), (0.35, 1.1, 0.35), (LR,), "wall", ("black", "brown", "white"), ("wood", "plastic")),
    _spec("painting", P.framed, (0.5, 0.4, 0.03), (1.2, 0.9, 0.04), (LR, BE, DI, HA, OF), "on_wall", ("gold", "black", "white", "brown"), ("canvas", "wood"), mount_height=(1.25, 1.5)),
    _spec("clock", P.clock, (0.3, 0.3, 0.04), (0.45, 0.45, 0.05), (LR, KI, DI, OF, HA), "on_wall", ("black", "white", "silver", "brown"), ("metal", "wood", "plastic"), mount_height=(1.65, 1.9)),
    _spec("mirror", partial(P.framed, inner=P.GLASS), (0.5, 0.7, 0.03), (0.8, 1.0, 0.04), (BA, BE, HA), "on_wall", ("silver", "gold", "black", "white"), ("glass", "metal", "wood"), mount_height=(1.15, 1.3)),
    _spec("vase", P.vase, (0.12, 0.25, 0.12), (0.2, 0.45, 0.2), (LR, DI, HA), "on_surface", ("white", "blue", "terracotta", "green", "yellow"), ("ceramic", "porcelain", "glass"), hosts=("dining table", "coffee table", "sideboard", "side table", "dresser")),
    _spec("table lamp", P.lamp, (0.22, 0.35, 0.22), (0.35, 0.55, 0.35), (LR, BE, OF), "on_surface", ("white", "cream", "beige", "black", "gold"), ("fabric", "ceramic", "metal"), hosts=("nightstand", "side table", "desk", "dresser")),
    # kitchen
    _spec("fridge", partial(P.appliance, split=0.33), (0.6, 1.7, 0.65), (0.85, 1.95, 0.75), (KI,), "wall", ("white", "silver", "black"), ("metal", "steel")),
    _spec("oven", partial(P.appliance, window=True, top=True), (0.6, 0.85, 0.6), (0.76, 0.92, 0.65), (KI,), "wall", ("white", "silver", "black"), ("metal", "steel")),
    _spec("counter", P.counter, (1.2, 0.9, 0.6), (2.2, 0.94, 0.65), (KI,), "wall", ("white", "grey", "light brown", "sage", "navy"), ("wood", "marble", "stone")),
    _spec("sink", P.sink, (0.5, 1.0, 0.45), (0.95, 1.1, 0.6), (KI, BA), "wall", ("white", "grey", "light brown", "sage"), ("ceramic", "porcelain", "steel")),
    _spec("dishwasher", partial(P.cabinet, doors=1), (0.6, 0.82, 0.6), (0.6, 0.88, 0.62), (KI,), "wall", ("white", "silver", "black"), ("metal", "steel")),
    _spec("microwave", partial(P.appliance, window=True), (0.45, 0.26, 0.32), (0.55, 0.32, 0.4), (KI,), "on_surface", ("white", "silver", "black"), ("metal", "plastic"), hosts=("counter", "kitchen island")),
    _spec("kitchen island", P.counter, (1.2, 0.9, 0.7), (1.8, 0.94, 0.9), (KI,), "free", ("white", "grey", "light brown", "navy", "sage"), ("wood", "marble", "stone")),
    _spec("stool", P.table, (0.35, 0.65, 0.35), (0.42, 0.78, 0.42), (KI,), "free", ("black", "brown", "white", "light brown"), ("wood", "metal")),
    _spec("dining table", P.table, (1.2, 0.72, 0.8), (2.0, 0.78, 1.0), (DI, KI), "free", WOODS, ("wood", "oak", "walnut", "pine", "glass")),
    _spec("chair", P.chair, (0.42, 0.85, 0.45), (0.5, 1.0, 0.52), (DI, KI, BE), "free", WOODS + ("red", "blue", "green"), ("wood", "metal", "plastic")),
    _spec("sideboard", partial(P.cabinet, doors=3), (1.2, 0.8, 0.42), (1.8, 0.9, 0.5), (DI, LR), "wall", WOODS, ("wood", "oak", "walnut")),
    _spec("cabinet", P.cabinet, (0.6, 0.8, 0.35), (1.0, 1.9, 0.5), (KI, DI, OF, HA, BA, LR), "wall", WOODS + ("grey", "sage"), ("wood", "metal", "pine")),
    _spec("trash can", P.bin_, (0.25, 0.35, 0.25), (0.4, 0.7, 0.4), (KI, OF, BA), "wall", ("silver", "black", "white", "grey"), ("metal", "plastic", "steel")),
    _spec("washing machine", partial(P.appliance, window=True), (0.6, 0.85, 0.55), (0.6, 0.9, 0.62), (BA, KI), "wall", ("white", "silver", "grey"), ("metal", "plastic")),
    # bedroom
    _spec("bed", P.bed, (0.95, 0.9, 1.95), (1.8, 1.2, 2.15), (BE,), "wall", WOODS + ("grey", "navy", "beige"), ("wood", "fabric", "metal")),
    _spec("nightstand", partial(P.cabinet, drawers=2), (0.4, 0.5, 0.35), (0.55, 0.65, 0.45), (BE,), "wall", WOODS, ("wood", "oak", "walnut")),
    _spec("wardrobe", P.cabinet, (1.0, 1.9, 0.55), (1.8, 2.2, 0.65), (BE, HA), "wall", WOODS, ("wood", "oak", "pine")),
    _spec("dresser", partial(P.cabinet, drawers=3), (0.9, 0.75, 0.45), (1.4, 1.0, 0.55), (BE,), "wall", WOODS, ("wood", "oak", "walnut")),
    _spec("laundry basket", partial(P.bin_, rim=None), (0.4, 0.5, 0.3), (0.55, 0.65, 0.45), (BE, BA), "wall", ("beige", "white", "brown", "grey"), ("wicker", "plastic", "fabric")),
    # office
    _spec("desk", P.desk, (1.0, 0.72, 0.55), (1.6, 0.78, 0.8), (OF, BE), "wall", WOODS, ("wood", "oak", "metal", "glass")),
    _spec("office chair", P.office_chair, (0.55, 0.95, 0.55), (0.65, 1.15, 0.62), (OF, BE), "free", ("black", "grey", "blue", "red"), ("fabric", "leather", "plastic")),
    _spec("monitor", P.screen, (0.5, 0.35, 0.18), (0.7, 0.5, 0.22), (OF, BE), "on_surface", ("black", "silver", "white"), ("plastic", "metal"), hosts=("desk",)),
    _spec("laptop", P.laptop, (0.32, 0.22, 0.22), (0.38, 0.25, 0.26), (OF, BE, LR), "on_surface", ("silver", "black", "grey"), ("metal", "plastic"), hosts=("desk", "coffee table", "dining table")),
    _spec("printer", P.block, (0.4, 0.2, 0.35), (0.5, 0.28, 0.45), (OF,), "on_surface", ("white", "black", "grey"), ("plastic",), hosts=("desk", "filing cabinet", "cabinet")),
    _spec("filing cabinet", partial(P.cabinet, drawers=3), (0.4, 0.7, 0.5), (0.5, 1.3, 0.62), (OF,), "wall", ("grey", "silver", "black", "white"), ("metal", "steel")),
    # bathroom
    _spec("toilet", P.toilet, (0.38, 0.75, 0.62), (0.45, 0.85, 0.72), (BA,), "wall", ("white", "cream"), ("ceramic", "porcelain")),
    _spec("bathtub", P.bathtub, (1.5, 0.55, 0.7), (1.8, 0.62, 0.8), (BA,), "wall", ("white", "cream", "light blue"), ("ceramic", "porcelain", "stone")),
    _spec("shower", P.shower, (0.8, 2.0, 0.8), (1.0, 2.1, 1.0), (BA,), "wall", ("white", "grey"), ("ceramic", "glass", "tile")),
    _spec("towel rack", P.towel_rack, (0.5, 0.5, 0.08), (0.7, 0.7, 0.1), (BA,), "on_wall", ("white", "blue", "green", "pink", "yellow"), ("fabric", "metal"), mount_height=(0.85, 1.0)),
    # hallway
    _spec("bench", P.bench, (1.0, 0.42, 0.35), (1.5, 0.48, 0.45), (HA, DI), "wall", WOODS, ("wood", "oak", "pine", "metal")),
    _spec("coat rack", P.coat_rack, (0.45, 1.7, 0.45), (0.55, 1.85, 0.55), (HA,), "wall", ("black", "brown", "white", "silver"), ("wood", "metal")),
    _spec("shoe rack", partial(P.shelf, shelves=3, books=False), (0.6, 0.45, 0.3), (1.0, 0.8, 0.35), (HA,), "wall", WOODS, ("wood", "metal", "pine")),
    _spec("umbrella stand", P.bin_, (0.22, 0.5, 0.22), (0.3, 0.6, 0.3), (HA,), "wall", ("black", "silver", "terracotta", "blue"), ("metal", "ceramic")),
]

CATEGORIES: dict[str, CategorySpec] = {s.name: s for s in _SPECS}


def category(name: str) -> CategorySpec:
    """The spec of a category; NavmemError naming the known ones if there is none."""
    try:
        return CATEGORIES[name]
    except KeyError:
        raise NavmemError(f"unknown object category {name!r}; known: {', '.join(sorted(CATEGORIES))}") from None


def rotate_local(x: float, z: float, yaw: float) -> tuple[float, float]:
    """A local floor offset (x, z) rotated by yaw into the world frame (see the module docstring)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x + s * z, -s * x + c * z


def build_parts(name: str, size: Vec3, position: Vec3, yaw: float, color: Vec3) -> tuple[Box, ...]:
    """World boxes of a `name` object of full `size` whose base centre is at `position` (y = base height)."""
    spec = category(name)
    w, h, d = size
    if min(size) <= 0:
        raise NavmemError(f"category {name!r}: size {size} must be positive in every axis")
    px, py, pz = position
    boxes = []
    for part in spec.builder(w, h, d):
        cx, cy, cz = part.center
        ox, oz = rotate_local(cx, cz, yaw)
        boxes.append(Box((px + ox, py + cy, pz + oz), part.half, yaw, part.color if part.color is not None else color))
    return tuple(boxes)


# Other names an open-vocabulary instruction may use for a category (HM3D-OVON asks for objects by
# names outside the training vocabulary). Each synonym names one category only, so an instruction
# still points at one set of instances.
SYNONYMS: dict[str, tuple[str, ...]] = {
    "sofa": ("couch", "settee"),
    "armchair": ("easy chair",),
    "coffee table": ("low table",),
    "side table": ("end table",),
    "tv stand": ("media console",),
    "tv": ("television",),
    "bookshelf": ("bookcase",),
    "lamp": ("floor lamp",),
    "plant": ("potted plant", "houseplant"),
    "ottoman": ("footstool", "pouf"),
    "speaker": ("loudspeaker",),
    "painting": ("picture", "artwork"),
    "clock": ("wall clock",),
    "vase": ("flower vase",),
    "table lamp": ("desk lamp",),
    "fridge": ("refrigerator",),
    "oven": ("stove", "cooker"),
    "counter": ("countertop",),
    "sink": ("basin",),
    "microwave": ("microwave oven",),
    "stool": ("bar stool",),
    "sideboard": ("buffet",),
    "trash can": ("garbage bin", "wastebasket"),
    "washing machine": ("washer",),
    "nightstand": ("bedside table",),
    "wardrobe": ("closet", "armoire"),
    "dresser": ("chest of drawers",),
    "laundry basket": ("hamper",),
    "office chair": ("desk chair", "swivel chair"),
    "monitor": ("computer screen",),
    "laptop": ("notebook computer",),
    "filing cabinet": ("file cabinet",),
    "toilet": ("commode",),
    "bathtub": ("tub",),
    "towel rack": ("towel rail",),
    "coat rack": ("coat stand",),
    "umbrella stand": ("umbrella holder",),
}


def vocabulary() -> dict[str, str]:
    """Every name an instruction may use -> the category it means (the category's own name included)."""
    out = {name: name for name in CATEGORIES}
    for name, others in SYNONYMS.items():
        for other in others:
            if other in out:
                raise NavmemError(f"synonym {other!r} of {name!r} already names {out[other]!r}")
            out[other] = name
    return out
