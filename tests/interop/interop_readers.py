"""Readers written from the published dataclass fields, as the projects' loaders build their records.

habitat-lab and VLN-CE construct attrs classes with ``Cls(**record)`` (keyword-only), so an unknown
field is a TypeError and a missing required one too. These stand-ins use stdlib dataclasses with the
same field names and defaults; the loaders' steps follow VLN-CE's ``VLNCEDatasetV1.from_json``,
habitat-lab's ``ObjectNavDatasetV1.from_json`` and GOAT-Bench's ``GoatDatasetV1.from_json``.
"""

from __future__ import annotations

import gzip
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(kw_only=True)
class HabitatEpisode:
    episode_id: str
    scene_id: str
    scene_dataset_config: str = "default"
    additional_obj_config_paths: list = field(default_factory=list)
    start_position: list
    start_rotation: list
    info: dict | None = None


@dataclass(kw_only=True)
class NavigationGoal:
    position: list
    radius: float | None = None


@dataclass(kw_only=True)
class InstructionData:
    instruction_text: str
    instruction_tokens: list | None = None


@dataclass(kw_only=True)
class VLNExtendedEpisode(HabitatEpisode):
    goals: list | None = None
    reference_path: list | None = None
    instruction: Any = None
    trajectory_id: int | str | None = None


@dataclass(kw_only=True)
class AgentState:
    position: list
    rotation: list | None = None


@dataclass(kw_only=True)
class ObjectViewLocation:
    agent_state: Any
    iou: float | None = None


@dataclass(kw_only=True)
class ObjectGoal(NavigationGoal):
    object_id: str | int | None = None
    object_name: str | None = None
    object_name_id: int | None = None
    object_category: str | None = None
    room_id: str | None = None
    room_name: str | None = None
    view_points: list | None = None


@dataclass(kw_only=True)
class NavigationEpisode(HabitatEpisode):
    goals: list = field(default_factory=list)
    start_room: str | None = None
    shortest_paths: list | None = None


@dataclass(kw_only=True)
class ObjectGoalNavEpisode(NavigationEpisode):
    object_category: str | None = None


@dataclass(kw_only=True)
class GoatEpisode(NavigationEpisode):
    object_category: str | None = None
    tasks: list = field(default_factory=list)


def _load(path: Path) -> dict:
    return json.loads(gzip.decompress(Path(path).read_bytes()))


def read_vlnce_r2r(path: Path) -> list[VLNExtendedEpisode]:
    """VLN-CE's loader: the vocabulary, then each record into its classes; tokens must index the vocabulary."""
    data = _load(path)
    words = data["instruction_vocab"]["word_list"]
    out = []
    for record in data["episodes"]:
        episode = VLNExtendedEpisode(**record)
        episode.instruction = InstructionData(**episode.instruction)
        assert isinstance(episode.instruction.instruction_text, str)
        assert all(isinstance(t, int) and 0 <= t < len(words) for t in episode.instruction.instruction_tokens or [])
        episode.goals = [NavigationGoal(**g) for g in episode.goals or []]
        out.append(episode)
    return out


def _objectnav_file(data: dict) -> list[ObjectGoalNavEpisode]:
    goals_by_category = {}
    for key, goals in data["goals_by_category"].items():
        built = []
        for g in goals:
            g = dict(g)
            g.pop("children_object_categories", None)  # OVON's loader drops it before ObjectGoal(**)
            goal = ObjectGoal(**g)
            goal.view_points = [ObjectViewLocation(**v) for v in goal.view_points or []]
            for v in goal.view_points:
                v.agent_state = AgentState(**v.agent_state)
            built.append(goal)
        goals_by_category[key] = built
    out = []
    for record in data["episodes"]:
        episode = ObjectGoalNavEpisode(**record)
        episode.goals = goals_by_category[f"{os.path.basename(episode.scene_id)}_{episode.object_category}"]
        out.append(episode)
    return out


def read_objectnav_split(path: Path) -> list[ObjectGoalNavEpisode]:
    """habitat-lab's split loading: the top file's maps, then every ``content/*.json.gz``."""
    top = _load(path)
    assert "category_to_task_category_id" in top and top["episodes"] == []
    out = []
    for content in sorted((Path(path).parent / "content").glob("*.json.gz")):
        out.extend(_objectnav_file(_load(content)))
    return out


def read_goat_split(path: Path) -> list[GoatEpisode]:
    """GOAT-Bench's loader over the split's content files, each task resolved as it resolves them."""
    out = []
    for content in sorted((Path(path).parent / "content").glob("*.json.gz")):
        data = _load(content)
        goals = data["goals"]
        for record in data["episodes"]:
            record = dict(record, goals=[])
            episode = GoatEpisode(**record)
            for category, kind, instance in episode.tasks:
                same = [x for x in goals.values() if x[0]["object_category"] == category]
                assert len(same) == 1, f"more than one goal key for {category}"
                same[0][0]["children_object_categories"]  # noqa: B018 - the loader reads it
                if kind == "object":
                    episode.goals.append(same[0])
                else:
                    chosen = [x for x in same[0] if x["object_id"] == instance]
                    assert chosen and isinstance(chosen[0]["lang_desc"], str)
                    episode.goals.append(chosen)
            out.append(episode)
    return out
