"""Habitat's ObjectNav and OVON episodes <-> navmem `Episode`s.

An ObjectNav record (habitat-lab's ``ObjectGoalNavEpisode``): ``episode_id``, ``scene_id``,
``scene_dataset_config``, ``additional_obj_config_paths``, ``start_position``, ``start_rotation``
[x, y, z, w], ``info``, ``goals`` (empty in files), ``start_room``, ``shortest_paths`` and
``object_category``. The goals live once per file in ``goals_by_category``, keyed
``<scene basename>_<category>`` (the basename keeps its ``.glb``): a list of ``ObjectGoal``s
(``position``, ``radius``, ``object_id``, ``object_name``, ``object_name_id``, ``object_category``,
``room_id``, ``room_name``, ``view_points``: ``ObjectViewLocation``s of an ``agent_state``
(``position``, full quaternion ``rotation``) and an ``iou``). A split's files are
``<split>.json.gz`` (the category maps, no episodes) and ``content/<scene>.json.gz``.
OVON (HM3D-OVON) is the same layout; its goals also list ``children_object_categories``.

In navmem the episode has one `Goal`: the category as its instruction and text, the first
instance's position, and every instance's view points as its targets (success is measured to the
nearest, within ``radius``: the goal's own, else habitat's ObjectNav success distance of 0.1 m).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.interop.instances import Instance, goal_instances

SUCCESS_DISTANCE = 0.1  # habitat-lab's ObjectNav success distance, to the nearest view point
IDENTITY = [0.0, 0.0, 0.0, 1.0]


def goals_key(scene_id: str, category: str) -> str:
    """habitat's ``ObjectGoalNavEpisode.goals_key``: ``<basename of scene_id>_<category>``."""
    return f"{os.path.basename(scene_id)}_{category}"


def view_positions(goals: Sequence[dict[str, Any]], where: str) -> list[Any]:
    """Every view point's agent position over `goals` (an instance without view points: its own position)."""
    out: list[Any] = []
    for k, g in enumerate(goals):
        if not isinstance(g, dict) or "position" not in g:
            raise NavmemError(f"{where}: goal {k} must be an object with a 'position'")
        views = g.get("view_points") or []
        if not isinstance(views, list):
            raise NavmemError(f"{where}: goal {k}: field 'view_points' must be a list")
        for v in views:
            state = v.get("agent_state") if isinstance(v, dict) else None
            if not isinstance(state, dict) or "position" not in state:
                raise NavmemError(f"{where}: goal {k}: a view point lacks 'agent_state.position'")
            out.append(state["position"])
        if not views:
            out.append(g["position"])
    return out


def navmem_goal(goals: Sequence[dict[str, Any]], instruction: str, category: str, where: str,
                default_radius: float = SUCCESS_DISTANCE) -> dict[str, Any]:
    """The navmem goal dict of one or more habitat ObjectGoals (module doc)."""
    if not goals:
        raise NavmemError(f"{where}: no goal instances")
    radius = goals[0].get("radius")
    object_id = goals[0].get("object_id") if len(goals) == 1 else None
    return {"position": goals[0]["position"], "radius": radius if isinstance(radius, (int, float)) else default_radius,
            "instruction": instruction, "category": category,
            "object_id": object_id if isinstance(object_id, int) and not isinstance(object_id, bool) else None,
            "view_points": view_positions(goals, where)}


def to_episode(record: dict[str, Any], goals_by_category: dict[str, Any], episode_id: str, where: str) -> Episode:
    """An ObjectNav/OVON record as a navmem Episode, its goals looked up in `goals_by_category`."""
    for name in ("scene_id", "start_position", "start_rotation", "object_category"):
        if name not in record:
            raise NavmemError(f"{where}: missing field {name!r}")
    category = record["object_category"]
    if not isinstance(category, str):
        raise NavmemError(f"{where}: field 'object_category' must be text")
    key = goals_key(str(record["scene_id"]), category)
    goals = goals_by_category.get(key)
    if not isinstance(goals, list) or not goals:
        raise NavmemError(f"{where}: goals_by_category has no goals for {key!r}")
    info = record.get("info") or {}
    d = {"episode_id": episode_id, "scene_id": record["scene_id"], "start_position": record["start_position"],
         "start_rotation": record["start_rotation"],
         "goals": [navmem_goal(goals, category, category, f"{where}: goals_by_category[{key!r}]")],
         "instruction": category,
         "geodesic_distance": (info.get("geodesic_distance") or 0.0) if isinstance(info, dict) else 0.0}
    return Episode.from_dict(d, source=where)


def object_goal(goal: Any, instance: Instance, ovon: bool) -> dict[str, Any]:
    """One instance of a navmem Goal as a habitat ``ObjectGoal`` record, with its own view points."""
    record = {"position": list(instance.position), "radius": float(goal.radius), "object_id": instance.object_id,
              "object_name": f"{goal.category}_{instance.object_id}", "object_name_id": None,
              "object_category": goal.category, "room_id": None, "room_name": None,
              "view_points": [{"agent_state": {"position": list(p), "rotation": list(IDENTITY)}, "iou": 1.0}
                              for p in instance.view_points]}
    if ovon:
        record["children_object_categories"] = []
    return record


def from_episode(episode: Episode) -> dict[str, Any]:
    """A single-goal navmem Episode as an ``ObjectGoalNavEpisode`` record with exactly its published fields."""
    if len(episode.goals) != 1 or not episode.goals[0].category:
        raise NavmemError(f"episode {episode.episode_id}: an ObjectNav episode needs one goal with a category "
                          f"(this one has {len(episode.goals)}); export chains as goat")
    return {"episode_id": episode.episode_id, "scene_id": episode.scene_id, "scene_dataset_config": "default",
            "additional_obj_config_paths": [], "start_position": list(episode.start_position),
            "start_rotation": list(episode.start_rotation),
            "info": {"geodesic_distance": float(episode.geodesic_distance)}, "goals": [], "start_room": None,
            "shortest_paths": None, "object_category": episode.goals[0].category}


def goals_by_category(episodes: Sequence[Episode], ovon: bool) -> dict[str, list[dict[str, Any]]]:
    """``goals_by_category`` for `episodes`: per key, each instance once (`navmem.interop.instances`)."""
    out: dict[str, list[dict[str, Any]]] = {}
    seen: dict[str, set[Any]] = {}
    for e in episodes:
        for j, g in enumerate(e.goals):
            key = goals_key(e.scene_id, str(g.category))
            for instance in goal_instances(e, j):
                if instance.object_id in seen.setdefault(key, set()):
                    continue
                seen[key].add(instance.object_id)
                out.setdefault(key, []).append(object_goal(g, instance, ovon))
    return out


def category_maps(episodes: Sequence[Episode]) -> dict[str, Any]:
    """The split file's ``category_to_task_category_id`` and ``category_to_mp3d_category_id``."""
    cats = sorted({str(g.category) for e in episodes for g in e.goals})
    ids = {c: i for i, c in enumerate(cats)}
    return {"category_to_task_category_id": ids, "category_to_mp3d_category_id": dict(ids)}
