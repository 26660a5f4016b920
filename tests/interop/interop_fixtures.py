"""Synthetic habitat datasets built from the published schemas (VLN-CE RxR, ObjectNav, OVON, GOAT-Bench).

Field names follow the projects' dataclasses: habitat-lab's ``ObjectGoalNavEpisode``, ``ObjectGoal``,
``ObjectViewLocation`` and ``AgentState``; VLN-CE's ``VLNExtendedEpisode`` and
``ExtendedInstructionData``; GOAT-Bench's ``GoatEpisode`` with ``[category, kind, instance]`` tasks.
Numbers are habitat-style (5 decimals, -0.0 in rotations) so a round trip must keep them as values.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

QUAT = [-0.0, 0.70711, -0.0, 0.70711]


def write_gz(path: Path, payload: Any) -> Path:
    """Gzipped JSON at `path` (parents made)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(json.dumps(payload).encode()))
    return path


def rxr_dataset(root: Path) -> Path:
    """An RxR guide file and its ``_gt`` file; returns the episodes file."""
    episodes = []
    gt = {}
    for i in range(3):
        episodes.append({
            "episode_id": 100 + i, "trajectory_id": 7 + i, "scene_id": "mp3d/zsNo4HB9uLZ/zsNo4HB9uLZ.glb",
            "start_position": [1.25 + i, 0.07229, -3.5], "start_rotation": QUAT,
            "info": {"geodesic_distance": 6.12345 + i},
            "goals": [{"position": [4.0, 0.07229, -1.0 - i], "radius": 3.0}],
            "reference_path": [[1.25 + i, 0.07229, -3.5], [4.0, 0.07229, -1.0 - i]],
            "instruction": {"instruction_id": str(5000 + i), "instruction_text": f"Go past the sofa, take turn {i}.",
                            "language": ["en-IN", "hi-IN", "te-IN"][i], "annotator_id": "23",
                            "edit_distance": 0.071, "timed_instruction": [{"word": "Go", "start_time": 0.5,
                                                                          "end_time": 0.75}],
                            "instruction_tokens": [], "split": "val_unseen"},
        })
        gt[str(100 + i)] = {"locations": [[1.25 + i, 0.07229, -3.5]], "forward_steps": 4, "actions": [1, 1, 2, 0]}
    write_gz(root / "val_unseen_guide_gt.json.gz", gt)
    return write_gz(root / "val_unseen_guide.json.gz", {"episodes": episodes})


def _object_goal(scene: str, category: str, object_id: int, x: float, ovon: bool) -> dict[str, Any]:
    goal = {"position": [x, 0.5, 2.0], "radius": None, "object_id": object_id,
            "object_name": f"{category}_{object_id}", "object_name_id": None, "object_category": category,
            "room_id": None, "room_name": None,
            "view_points": [{"agent_state": {"position": [x + dx, 0.07229, 2.8], "rotation": QUAT}, "iou": 0.61}
                            for dx in (-0.5, 0.5)]}
    if ovon:
        goal["children_object_categories"] = []
    return goal


def objectnav_split(root: Path, ovon: bool = False) -> Path:
    """An ObjectNav (or OVON) split: ``val/val.json.gz`` + two ``content/<scene>.json.gz``; returns the split file."""
    scenes = ["hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb", "hm3d/val/00802-wcojb4TFT35/wcojb4TFT35.basis.glb"]
    categories = ["chair", "bed"]
    for s, scene in enumerate(scenes):
        base = scene.split("/")[-1]
        gbc = {f"{base}_{c}": [_object_goal(scene, c, 10 * s + k, 1.0 + k, ovon)] for k, c in enumerate(categories)}
        episodes = [{"episode_id": str(k), "scene_id": scene, "scene_dataset_config": "hm3d.scene_dataset_config.json",
                     "additional_obj_config_paths": [], "start_position": [-1.0, 0.07229, 0.5 + k],
                     "start_rotation": QUAT,
                     "info": {"geodesic_distance": 5.5 + k, "euclidean_distance": 4.0, "closest_goal_object_id": 10 * s},
                     "goals": [], "start_room": None, "shortest_paths": None,
                     "object_category": categories[k % 2]} for k in range(3)]
        if ovon:
            for e in episodes:
                e["children_object_categories"] = []
        write_gz(root / "val" / "content" / f"{base.split('.')[0]}.json.gz",
                 {"episodes": episodes, "goals_by_category": gbc})
    maps = {"category_to_task_category_id": {"chair": 0, "bed": 1},
            "category_to_mp3d_category_id": {"chair": 3, "bed": 11}}
    return write_gz(root / "val" / "val.json.gz", {"episodes": [], **maps})


def goat_split(root: Path) -> Path:
    """A GOAT-Bench split with one content file: an object, a description and an image sub-task."""
    scene = "hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"
    base = scene.split("/")[-1]
    goals = {}
    for k, c in enumerate(("chair", "bed", "tv")):
        goal = _object_goal(scene, c, 40 + k, 1.0 + k, ovon=True)
        goal["lang_desc"] = f"the {c} by the window"
        goal["image_goals"] = [{"position": [1.0, 1.2, 3.0], "rotation": QUAT, "hfov": 42, "image_dimensions": [512, 512],
                                "frame_coverage": 0.2, "object_coverage": 0.6}]
        goals[f"{base}_{c}"] = [goal]
    episodes = [{"episode_id": str(k), "scene_id": scene, "scene_dataset_config": "hm3d.scene_dataset_config.json",
                 "additional_obj_config_paths": [], "start_position": [-1.0, 0.07229, 0.5], "start_rotation": QUAT,
                 "info": {"geodesic_distance": 5.0}, "goals": [], "object_category": None,
                 "tasks": [["chair", "object", None], ["bed", "description", 41], ["tv", "image", 42]]} for k in range(2)]
    write_gz(root / "val_seen" / "content" / "TEEsavR23oF.json.gz", {"episodes": episodes, "goals": goals})
    return write_gz(root / "val_seen" / "val_seen.json.gz", {"episodes": []})
