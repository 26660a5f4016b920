"""What furnishes each room kind: an ordered list of entries, hosts before the things that need them.

An entry draws a count in [lo, hi] with probability `prob` (else none), then places each instance
by its category's placement, or relative to an already placed `host` category:
- "front": in front of the host, facing it (a coffee table before the sofa, a chair at the desk);
- "beside": against the same wall next to it (nightstands by the bed);
- "around": on the sides of a table, facing it (dining chairs);
- "opposite": on the facing wall (the tv stand across from the sofa);
- "on": on the host's top (a monitor on the desk), for "on_surface" categories;
- "above": on the wall above it (a mirror over the sink), for "on_wall" categories.
Wall-hung entries come last so they can avoid the tall furniture already standing below.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Entry:
    """One line of a room's furnishing list."""

    category: str
    lo: int = 1
    hi: int = 1
    prob: float = 1.0
    relation: str = ""
    host: str = ""
    gap: float = 0.1  # distance to the host for "front" / "beside" / "around"


RELATIONS = ("", "front", "beside", "around", "opposite", "on", "above")

FURNISHING: dict[str, tuple[Entry, ...]] = {
    "living room": (
        Entry("sofa"),
        Entry("coffee table", prob=0.85, relation="front", host="sofa", gap=0.4),
        Entry("tv stand", relation="opposite", host="sofa"),
        Entry("tv", relation="on", host="tv stand"),
        Entry("side table", prob=0.5, relation="beside", host="sofa"),
        Entry("fireplace", prob=0.25),
        Entry("piano", prob=0.2),
        Entry("bookshelf", prob=0.5),
        Entry("sideboard", prob=0.15),
        Entry("armchair", 1, 2, prob=0.6),
        Entry("ottoman", prob=0.3),
        Entry("speaker", 1, 2, prob=0.3, relation="beside", host="tv stand"),
        Entry("lamp", prob=0.6),
        Entry("plant", 1, 2, prob=0.8),
        Entry("vase", prob=0.4, relation="on", host="coffee table"),
        Entry("laptop", prob=0.15, relation="on", host="coffee table"),
        Entry("table lamp", prob=0.6, relation="on", host="side table"),
        Entry("painting", 1, 2, prob=0.9),
        Entry("clock", prob=0.4),
    ),
    "kitchen": (
        Entry("counter", 1, 2),
        Entry("fridge"),
        Entry("oven", prob=0.9, relation="beside", host="counter"),
        Entry("sink", relation="beside", host="counter"),
        Entry("dishwasher", prob=0.5, relation="beside", host="sink"),
        Entry("kitchen island", prob=0.35),
        Entry("stool", 1, 3, prob=0.8, relation="front", host="kitchen island"),
        Entry("dining table", prob=0.3),
        Entry("chair", 2, 4, relation="around", host="dining table"),
        Entry("cabinet", prob=0.4),
        Entry("washing machine", prob=0.2),
        Entry("trash can", prob=0.8),
        Entry("plant", prob=0.3),
        Entry("microwave", prob=0.7, relation="on", host="counter"),
        Entry("clock", prob=0.4),
    ),
    "bedroom": (
        Entry("bed"),
        Entry("nightstand", 1, 2, relation="beside", host="bed", gap=0.08),
        Entry("wardrobe", prob=0.85),
        Entry("dresser", prob=0.6),
        Entry("desk", prob=0.3),
        Entry("chair", relation="front", host="desk", gap=0.08),
        Entry("tv stand", prob=0.15, relation="opposite", host="bed"),
        Entry("tv", relation="on", host="tv stand"),
        Entry("armchair", prob=0.3),
        Entry("laundry basket", prob=0.5),
        Entry("plant", prob=0.4),
        Entry("lamp", prob=0.3),
        Entry("table lamp", 1, 2, prob=0.7, relation="on", host="nightstand"),
        Entry("laptop", prob=0.5, relation="on", host="desk"),
        Entry("mirror", prob=0.5),
        Entry("painting", 1, 2, prob=0.8),
    ),
    "bathroom": (
        Entry("toilet"),
        Entry("sink"),
        Entry("bathtub", prob=0.6),
        Entry("shower", prob=0.5),
        Entry("washing machine", prob=0.3),
        Entry("cabinet", prob=0.3),
        Entry("laundry basket", prob=0.4),
        Entry("trash can", prob=0.6),
        Entry("plant", prob=0.2),
        Entry("mirror", prob=0.9, relation="above", host="sink"),
        Entry("towel rack", prob=0.7),
    ),
    "dining room": (
        Entry("dining table"),
        Entry("chair", 4, 6, relation="around", host="dining table"),
        Entry("sideboard", prob=0.7),
        Entry("cabinet", prob=0.4),
        Entry("bench", prob=0.2),
        Entry("lamp", prob=0.3),
        Entry("plant", 1, 2, prob=0.7),
        Entry("vase", prob=0.6, relation="on", host="dining table"),
        Entry("vase", prob=0.3, relation="on", host="sideboard"),
        Entry("painting", 1, 2, prob=0.9),
        Entry("clock", prob=0.4),
    ),
    "office": (
        Entry("desk"),
        Entry("office chair", relation="front", host="desk", gap=0.08),
        Entry("filing cabinet", prob=0.6),
        Entry("bookshelf", 1, 2, prob=0.8),
        Entry("cabinet", prob=0.3),
        Entry("armchair", prob=0.3),
        Entry("lamp", prob=0.4),
        Entry("plant", prob=0.6),
        Entry("trash can", prob=0.6),
        Entry("monitor", prob=0.85, relation="on", host="desk"),
        Entry("laptop", prob=0.4, relation="on", host="desk"),
        Entry("table lamp", prob=0.3, relation="on", host="desk"),
        Entry("printer", prob=0.4, relation="on", host="filing cabinet"),
        Entry("painting", prob=0.6),
        Entry("clock", prob=0.3),
    ),
    "hallway": (
        Entry("bench", prob=0.6),
        Entry("coat rack", prob=0.6),
        Entry("shoe rack", prob=0.6),
        Entry("umbrella stand", prob=0.4),
        Entry("wardrobe", prob=0.2),
        Entry("cabinet", prob=0.3),
        Entry("side table", prob=0.3),
        Entry("vase", prob=0.7, relation="on", host="side table"),
        Entry("plant", 1, 2, prob=0.6),
        Entry("mirror", prob=0.6),
        Entry("painting", 1, 2, prob=0.8),
        Entry("clock", prob=0.3),
    ),
}
