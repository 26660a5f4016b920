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

from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.interop.instances import goal_instances, goal_record
from navmem.interop.objectnav import goals_key, navmem_goal, object_goal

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


# navmem's lifelong sub-task kinds as GOAT-Bench names them (a move-to chain's goals are descriptions)
GOAT_KIND = {"category": "object", "description": "description", "image": "image"}


def _kind(episode: Episode, index: int) -> str:
    return GOAT_KIND.get(str(goal_record(episode, index).get("kind")), "description")


def from_episode(episode: Episode) -> dict[str, Any]:
    """A navmem Episode as a GOAT-Bench record: one task per goal, of its lifelong kind (else a description)."""
    for g in episode.goals:
        if not g.category:
            raise NavmemError(f"episode {episode.episode_id}: a GOAT sub-task needs a goal category")
    tasks = [[g.category, _kind(episode, j), goal_instances(episode, j)[0].object_id]
             for j, g in enumerate(episode.goals)]
    return {"episode_id": episode.episode_id, "scene_id": episode.scene_id, "scene_dataset_config": "default",
            "additional_obj_config_paths": [], "start_position": list(episode.start_position),
            "start_rotation": list(episode.start_rotation),
            "info": {"geodesic_distance": float(episode.geodesic_distance)}, "goals": [], "tasks": tasks}


def image_goal(episode: Episode, index: int) -> dict[str, Any] | None:
    """GOAT-Bench's ``image_goals`` entry of an image sub-task: the camera that took the picture."""
    from navmem.sim.base import SimConfig, heading_to_quaternion

    record = goal_record(episode, index)
    pose = record.get("image_pose")
    if record.get("kind") != "image" or not isinstance(pose, list) or len(pose) != 4:
        return None
    camera = SimConfig()
    size = int((episode.info.get("sampler") or {}).get("size") or camera.width)
    return {"position": [pose[0], pose[1] + camera.camera_height, pose[2]],
            "rotation": list(heading_to_quaternion(pose[3])), "hfov": camera.hfov_deg,
            "image_dimensions": [size, size], "frame_covered": None, "image": record.get("image")}


def goals_of(episodes: Sequence[Episode]) -> dict[str, list[dict[str, Any]]]:
    """The file's ``goals``: each instance once, a description sub-task's text as its ``lang_desc``, an
    image sub-task's camera among its ``image_goals``."""
    out: dict[str, list[dict[str, Any]]] = {}
    for e in episodes:
        for j, g in enumerate(e.goals):
            key = goals_key(e.scene_id, str(g.category))
            instances = goal_instances(e, j)
            own = len(instances) == 1  # the goal is this one instance (a description, image or move-to goal)
            for instance in instances:
                found = [r for r in out.get(key, []) if r["object_id"] == instance.object_id]
                if found:
                    record = found[0]
                else:
                    record = object_goal(g, instance, ovon=True)
                    record["lang_desc"], record["image_goals"] = str(g.category), []
                    out.setdefault(key, []).append(record)
                if own and _kind(e, j) == "description" and g.instruction:
                    record["lang_desc"] = g.instruction
                image = image_goal(e, j) if own else None
                if image is not None:
                    record["image_goals"].append(image)
    return out
