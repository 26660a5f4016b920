"""The object instances behind a navmem goal, for the exports whose goal records list instances.

An objectnav goal (and a lifelong category goal) is *any* instance of its category: navmem keeps
one `Goal` whose `view_points` are every instance's, in instance order, and the episode's info says
which instances and how many view points each has (``object_ids``, ``view_points_per_object``,
``object_positions``: at the top of an objectnav episode's info, per sub-task in a lifelong one's
``subtasks``). Habitat's ObjectNav and GOAT-Bench files list each instance as its own ``ObjectGoal``
with its own view points, so an export splits them back. A goal without that record (a move-to, or
an episode file written before these fields) is one instance: its object id (or a made-up id from
its category and position) at its position, with all its view points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from navmem.episode import Episode, subtask_info

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Instance:
    """One object a goal can be reached at: its id, its position and its view points."""

    object_id: int | str
    position: Vec3
    view_points: tuple[Vec3, ...]


def goal_record(episode: Episode, index: int) -> dict[str, Any]:
    """The sampler's record of goal `index`: the lifelong sub-task's, or an objectnav episode's info."""
    info = episode.info or {}
    if info.get("task") == "objectnav" and index == 0:
        return info
    return subtask_info(episode, index)


def made_up_id(category: str | None, position: Sequence[float]) -> str:
    """An instance id for a goal with no object id: its category and position."""
    return f"{category}@{','.join(f'{v:.3f}' for v in position)}"


def goal_instances(episode: Episode, index: int) -> list[Instance]:
    """The instances of goal `index` of `episode` (module doc)."""
    goal = episode.goals[index]
    record = goal_record(episode, index)
    ids, counts = record.get("object_ids") or [], record.get("view_points_per_object") or []
    positions = record.get("object_positions") or []
    views = tuple(goal.view_points) or (goal.position,)
    if len(ids) > 1 and len(counts) == len(ids) and sum(counts) == len(goal.view_points):
        out, start = [], 0
        for k, (ident, n) in enumerate(zip(ids, counts)):
            own = views[start: start + n]
            start += n
            centre = tuple(float(sum(p[i] for p in own) / len(own)) for i in range(3)) if own else goal.position
            where = tuple(float(v) for v in positions[k]) if len(positions) == len(ids) else centre
            out.append(Instance(int(ident), where, tuple(own)))  # type: ignore[arg-type]
        return out
    ident: int | str
    if goal.object_id is not None:
        ident = goal.object_id
    elif len(ids) == 1:
        ident = int(ids[0])
    else:
        ident = made_up_id(goal.category, goal.position)
    return [Instance(ident, goal.position, views)]
