"""Goal specifications for the exploration pipelines: OVON categories and GOAT's three goal kinds.

An `ExplorationGoal` (not `agents.base.GoalSpec`, which is what an agent is told) says what the
agent is asked to find and which instances count as found:

* **category** (OVON's "find a …", GOAT's object goal): every reachable instance of the category is
  a target; the instruction is "find a <category>".
* **description** (GOAT's language goal): one instance, described by true facts from the scene
  graph: its colour and material (`SceneObject.color_name` / `material_name`), the kind of its
  room, and, when those do not single it out in the house, the nearest other object in its room
  ("next to the lamp") whose category occurs once in that room. An object that even then is not
  unique gets no description (GOAT descriptions name one instance).
* **image** (GOAT's image goal): one instance, shown in a frame rendered from a navigable pose
  in the object's room that faces the object's centre and sees it well (the most object pixels
  among a few sampled standing points, at least `min_fraction` of the frame).

Eligible goal objects are those the move-to sampler accepts as goals: a category outside
`EXCLUDED_CATEGORIES` whose footprint centre snaps (`snap_goal`: within 1.5 m, inside its own
room) onto the largest navigable island. Each target's snapped point is where answers point.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from navmem.errors import NavmemError
from navmem.scene.house import STRUCTURAL_CATEGORIES, House, SceneObject
from navmem.sim.base import AgentState, SceneGraph, Simulator
from navmem.sim.follower import GOAL_SNAP

Vec3 = tuple[float, float, float]

# Categories that are never goals: the building itself and the like (Habitat's uninformative classes).
EXCLUDED_CATEGORIES: tuple[str, ...] = STRUCTURAL_CATEGORIES + (
    "window", "rug", "carpet", "stairs", "railing", "beam", "column", "misc", "object", "unknown",
)
GOAL_KINDS: tuple[str, ...] = ("category", "description", "image")
NEAR_DISTANCE = 1.5  # metres between footprint centres for "next to the …"
IMAGE_DISTANCE = (0.8, 2.5)  # metres from the object's centre to the goal image's camera
IMAGE_CANDIDATES = 12  # standing points tried per goal image
IMAGE_INSTRUCTION = "find the object shown in the goal image"


@dataclass(frozen=True, eq=False)
class GoalImage:
    """A goal image: the frame, the pose it was rendered from, and the object's share of its pixels."""

    frame: np.ndarray
    pose: AgentState
    fraction: float


@dataclass(frozen=True, eq=False)
class ExplorationGoal:
    """What to find: kind, category, instruction, the target instances and their snapped points."""

    kind: str
    category: str
    instruction: str
    object_ids: tuple[int, ...]
    points: tuple[Vec3, ...]  # snapped navigable point of each target, same order as object_ids
    facts: dict = field(default_factory=dict)  # the description's claims (description goals)
    image: GoalImage | None = None  # image goals

    def point_of(self, object_id: int) -> Vec3:
        """The snapped point of one of the targets."""
        return self.points[self.object_ids.index(object_id)]

    def to_info(self) -> dict:
        """A JSON-ready summary (no pixels)."""
        info = {
            "kind": self.kind,
            "category": self.category,
            "instruction": self.instruction,
            "object_ids": list(self.object_ids),
            "points": [list(p) for p in self.points],
            "facts": self.facts,
        }
        if self.image is not None:
            p = self.image.pose
            info["image_pose"] = [*p.position, p.heading]
            info["image_fraction"] = self.image.fraction
        return info


def snap_goal(sim: Simulator, obj: SceneObject) -> Vec3 | None:
    """The object's snapped navigable point p*, or None when snapping fails.

    A snap that lands outside the object's own room (a painting whose wall is lined with furniture
    snapping through the wall into the next room) also fails: p* must lie on the side the object is
    seen from, or "move to the painting" would send the agent to another room.
    """
    p = sim.snap(tuple(obj.position), GOAL_SNAP)  # type: ignore[arg-type]
    if p is None or obj.room_id < 0:
        return p
    room = sim.scene_graph().room_at(p[0], p[2])
    return p if room is not None and room.room_id == obj.room_id else None


def goal_candidates(sim: Simulator) -> dict[int, Vec3]:
    """Eligible goal objects of the simulator's scene (module doc): instance id -> snapped point."""
    out: dict[int, Vec3] = {}
    for obj in sim.scene_graph().objects:
        if not obj.category or obj.category in EXCLUDED_CATEGORIES:
            continue
        p = snap_goal(sim, obj)
        if p is not None and sim.island_of(p) == 0:  # island 0: the largest
            out[obj.instance_id] = p
    return out


def article(word: str) -> str:
    """'a' or 'an' before `word` (by its first letter)."""
    return "an" if word[:1].lower() in "aeiou" else "a"


def category_instruction(category: str) -> str:
    """OVON's instruction: 'find a <category>'."""
    return f"find {article(category)} {category}"


def _room_kind(house: SceneGraph | House, room_id: int) -> str | None:
    room = next((r for r in house.rooms if r.room_id == room_id), None)
    return None if room is None else room.kind


def describe_object(house: SceneGraph | House, obj: SceneObject) -> tuple[str, dict] | None:
    """A GOAT-style description of `obj` from the scene graph, and its facts; None if not unique."""
    room = _room_kind(house, obj.room_id)
    if room is None:
        return None
    key = (obj.category, obj.color_name, obj.material_name, room)
    same = [o for o in house.objects if o.instance_id != obj.instance_id
            and (o.category, o.color_name, o.material_name, _room_kind(house, o.room_id)) == key]
    facts: dict = {"color": obj.color_name, "material": obj.material_name, "room": room, "near": None,
                   "near_id": None}
    text = f"find the {obj.color_name} {obj.material_name} {obj.category} in the {room}"
    if not same:
        return text, facts
    # Not unique by its attributes: add the nearest neighbour in its room, if that names one thing.
    in_room = [o for o in house.objects if o.room_id == obj.room_id and o.instance_id != obj.instance_id
               and o.category and o.category not in EXCLUDED_CATEGORIES]
    counts = Counter(o.category for o in in_room)
    near = [(math.dist(_xz(o), _xz(obj)), o.instance_id, o) for o in in_room
            if counts[o.category] == 1 and o.category != obj.category]
    near = [n for n in near if n[0] <= NEAR_DISTANCE]
    if not near:
        return None
    _, _, anchor = min(near, key=lambda n: (n[0], n[1]))
    # The anchor must tell the twins apart: none of them may be as close to an anchor of its category.
    for twin in same:
        if any(o.category == anchor.category and math.dist(_xz(o), _xz(twin)) <= NEAR_DISTANCE
               for o in house.objects if o.room_id == twin.room_id):
            return None
    facts["near"], facts["near_id"] = anchor.category, anchor.instance_id
    return f"{text} next to the {anchor.category}", facts


def _xz(obj: SceneObject) -> tuple[float, float]:
    return (float(obj.position[0]), float(obj.position[2]))


def render_goal_image(sim: Simulator, obj: SceneObject, rng: np.random.Generator,
                      min_fraction: float) -> GoalImage | None:
    """A frame of `obj` from a navigable pose in its room facing it (module doc); None if none sees it."""
    cx, cz = _xz(obj)
    lo, hi = IMAGE_DISTANCE
    pts = sim.navigable_points(within=(cx - hi, cz - hi, cx + hi, cz + hi))
    if not len(pts):
        return None
    xs, ys, zs = pts[:, 0], pts[:, 1], pts[:, 2]
    d = np.hypot(xs - cx, zs - cz)
    ok = (d >= lo) & (d <= hi)
    room = sim.scene_graph().room(obj.room_id)
    if room is not None:
        x0, z0, x1, z1 = room.bounds
        ok &= (xs >= x0) & (xs <= x1) & (zs >= z0) & (zs <= z1)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return None
    picks = rng.choice(idx, size=min(IMAGE_CANDIDATES, idx.size), replace=False)
    best: GoalImage | None = None
    for i in np.sort(picks):  # sorted: the render order (and the tie-break) depends only on the draw
        x, z = float(xs[i]), float(zs[i])
        heading = math.atan2(-(cx - x), -(cz - z))  # forward = (-sin h, -cos h) points at the object
        pose = AgentState((x, float(ys[i]), z), heading)
        obs = sim.set_state(pose)
        frac = float(np.count_nonzero(obs.semantic == obj.instance_id)) / obs.semantic.size
        if frac >= min_fraction and (best is None or frac > best.fraction):
            best = GoalImage(obs.rgb.copy(), pose, frac)
    return best


def make_goal(
    sim: Simulator, kind: str, target: int | str, candidates: dict[int, Vec3], rng: np.random.Generator,
    min_image_fraction: float = 0.02,
) -> ExplorationGoal | str:
    """A goal of `kind` for an instance id (description, image) or a category; a reason string on failure."""
    house = sim.scene_graph()
    if kind == "category":
        category = str(target)
        ids = tuple(sorted(i for i in candidates if house.object(i).category == category))
        if not ids:
            return "no reachable instance"
        return ExplorationGoal("category", category, category_instruction(category), ids,
                        tuple(candidates[i] for i in ids))
    if kind not in GOAL_KINDS:
        raise NavmemError(f"unknown goal kind {kind!r}; choose from {', '.join(GOAL_KINDS)}")
    obj = house.object(int(target))
    if obj.instance_id not in candidates:
        return "not a goal object"
    point = candidates[obj.instance_id]
    if kind == "description":
        described = describe_object(house, obj)
        if described is None:
            return "description not unique"
        text, facts = described
        return ExplorationGoal("description", obj.category, text, (obj.instance_id,), (point,), facts)
    image = render_goal_image(sim, obj, rng, min_image_fraction)
    if image is None:
        return "no goal image view"
    return ExplorationGoal("image", obj.category, IMAGE_INSTRUCTION, (obj.instance_id,), (point,), image=image)


def pick_goal(
    sim: Simulator, kind: str, candidates: dict[int, Vec3], rng: np.random.Generator, used: set[int],
    min_image_fraction: float = 0.02, tries: int = 6,
) -> ExplorationGoal | str:
    """A random goal of `kind`, preferring instances not in `used`; the last failure's reason if none."""
    if not candidates:
        return "no goal objects"
    house = sim.scene_graph()
    ids = sorted(candidates)
    fresh = [i for i in ids if i not in used] or ids
    reason = "no goal objects"
    for _ in range(tries):
        pick = fresh[int(rng.integers(len(fresh)))]
        target: int | str = house.object(pick).category if kind == "category" else pick
        goal = make_goal(sim, kind, target, candidates, rng, min_image_fraction)
        if isinstance(goal, ExplorationGoal):
            return goal
        reason = goal
    return reason
