"""GOAT-Bench episodes (``Goat-v1``) <-> navmem multi-step `Episode`s.

A GOAT-Bench record is a habitat ``NavigationEpisode`` (``episode_id``, ``scene_id``,
``scene_dataset_config``, ``additional_obj_config_paths``, ``start_position``, ``start_rotation``,
``info``, ``goals`` empty in files) with ``tasks``: one ``[category, kind, instance id]`` per
sub-task, kind ``object`` (any instance of the category), ``description`` (the instance whose
``lang_desc`` describes it) or ``image`` (the instance an ``image_goals`` view shows). The file's
``goals`` maps ``<scene basename>_<category>`` to the instances (habitat ``ObjectGoal`` fields plus
``lang_desc``, ``children_object_categories`` and, for image goals, ``image_goals``).

In navmem each sub-task is one `Goal` of a chained episode, in order: an object goal targets every
instance's view points; a description or image goal its one instance, the description (or "the
<category> in the goal image") as its instruction. GOAT-Bench's success distance is 1 m.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from navmem.errors import NavmemError
from navmem.interop.objectnav import goals_key, navmem_goal, object_goal
from navmem.tasks.episode import Episode

SUCCESS_DISTANCE = 1.0
KINDS = ("object", "description", "image")


def _task(task: Any, where: str) -> tuple[str, str, Any]:
    if isinstance(task, dict):  # the task-dict form some GOAT releases use
        kind = {"objectnav": "object", "languagenav": "description", "imagenav": "image"}.get(task.get("task_type"))
        task = [task.get("object_category"), kind, task.get("goal_object_id")]
    if not isinstance(task, list) or len(task) < 2 or not isinstance(task[0], str) or task[1] not in KINDS:
        raise NavmemError(f"{where}: a task must be [category, {'|'.join(KINDS)}, instance id], got {task!r}")
    return task[0], task[1], task[2] if len(task) > 2 else None


def _instances(goals: dict[str, Any], scene_id: str, category: str, where: str) -> list[dict[str, Any]]:
    key = goals_key(scene_id, category)
    found = goals.get(key)
    if not isinstance(found, list) or not found:
        raise NavmemError(f"{where}: the file's goals have no instances for {key!r}")
    return found


def to_episode(record: dict[str, Any], goals: dict[str, Any], episode_id: str, where: str) -> Episode:
    """A GOAT-Bench record as a navmem chained Episode (module doc)."""
    for name in ("scene_id", "start_position", "start_rotation", "tasks"):
        if name not in record:
            raise NavmemError(f"{where}: missing field {name!r}")
    if not isinstance(record["tasks"], list) or not record["tasks"]:
        raise NavmemError(f"{where}: field 'tasks' must be a non-empty list")
    scene = str(record["scene_id"])
    subgoals = []
    for k, raw in enumerate(record["tasks"]):
        category, kind, instance = _task(raw, f"{where}: tasks[{k}]")
        found = _instances(goals, scene, category, f"{where}: tasks[{k}]")
        if kind == "object":
            subgoals.append(navmem_goal(found, category, category, f"{where}: tasks[{k}]", SUCCESS_DISTANCE))
            continue
        chosen = [g for g in found if g.get("object_id") == instance]
        if not chosen:
            raise NavmemError(f"{where}: tasks[{k}]: no {category!r} instance with object_id {instance!r}")
        text = chosen[0].get("lang_desc") if kind == "description" else f"the {category} in the goal image"
        if not isinstance(text, str) or not text:
            raise NavmemError(f"{where}: tasks[{k}]: the instance has no 'lang_desc' text")
        subgoals.append(navmem_goal(chosen, text, category, f"{where}: tasks[{k}]", SUCCESS_DISTANCE))
    info = record.get("info") or {}
    d = {"episode_id": episode_id, "scene_id": scene, "start_position": record["start_position"],
         "start_rotation": record["start_rotation"], "goals": subgoals,
         "instruction": "; ".join(g["instruction"] for g in subgoals),
         "geodesic_distance": (info.get("geodesic_distance") or 0.0) if isinstance(info, dict) else 0.0}
    return Episode.from_dict(d, source=where)


def from_episode(episode: Episode) -> dict[str, Any]:
    """A navmem Episode as a GOAT-Bench record: every goal a description sub-task (its instruction the text)."""
    for g in episode.goals:
        if not g.category:
            raise NavmemError(f"episode {episode.episode_id}: a GOAT sub-task needs a goal category")
    return {"episode_id": episode.episode_id, "scene_id": episode.scene_id, "scene_dataset_config": "default",
            "additional_obj_config_paths": [], "start_position": list(episode.start_position),
            "start_rotation": list(episode.start_rotation),
            "info": {"geodesic_distance": float(episode.geodesic_distance)}, "goals": [],
            "tasks": [[g.category, "description", _instance_id(g)] for g in episode.goals]}


def _instance_id(goal: Any) -> Any:
    return goal.object_id if goal.object_id is not None else f"{goal.category}@{','.join(f'{v:.3f}' for v in goal.position)}"


def goals_of(episodes: Sequence[Episode]) -> dict[str, list[dict[str, Any]]]:
    """The file's ``goals`` for `episodes`: each instance once, with its description as ``lang_desc``."""
    out: dict[str, list[dict[str, Any]]] = {}
    for e in episodes:
        for g in e.goals:
            key = goals_key(e.scene_id, str(g.category))
            ident = _instance_id(g)
            if any(r["object_id"] == ident for r in out.get(key, [])):
                continue
            record = object_goal(e.scene_id, g, ovon=True)
            record["object_id"] = ident
            record["lang_desc"] = g.instruction or str(g.category)
            record["image_goals"] = []
            out.setdefault(key, []).append(record)
    return out
