"""VLN-CE's R2R and RxR episodes (`habitat_extensions` / `vlnce_baselines` readers) <-> navmem `Episode`s.

An R2R record (VLN-CE's ``VLNExtendedEpisode``): ``episode_id``, ``trajectory_id``, ``scene_id``,
``start_position``, ``start_rotation`` [x, y, z, w], ``info`` (``geodesic_distance``), ``goals``
(``NavigationGoal``: ``position``, ``radius``), ``reference_path``, and ``instruction``
(``InstructionData``: ``instruction_text``, ``instruction_tokens``). The file carries an
``instruction_vocab`` (``word_list``) that the tokens index. RxR's instruction is
``ExtendedInstructionData``: also ``instruction_id``, ``language``, ``annotator_id``,
``edit_distance``, ``timed_instruction`` and ``split``; its files are per role (``*_guide``,
``*_follower``), each with a ``_gt`` file of reference actions beside it.

VLN-CE's reader builds its dataclasses with ``Cls(**record)``, so an exported record holds exactly
the published fields: nothing navmem-only at the top level of an episode.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from navmem.episode import Episode
from navmem.errors import NavmemError

PAD, UNK = "<pad>", "<unk>"


def _field(record: dict[str, Any], name: str, where: str) -> Any:
    if name not in record:
        raise NavmemError(f"{where}: missing field {name!r}")
    return record[name]


def to_episode(record: dict[str, Any], episode_id: str, where: str) -> Episode:
    """A VLN-CE (R2R or RxR) record as a navmem Episode (the caller keeps the record itself for the way back)."""
    instruction = _field(record, "instruction", where)
    if not isinstance(instruction, dict) or not isinstance(instruction.get("instruction_text"), str):
        raise NavmemError(f"{where}: field 'instruction' must be an object with an 'instruction_text' string")
    goals = _field(record, "goals", where)
    if not isinstance(goals, list) or not goals:
        raise NavmemError(f"{where}: field 'goals' must be a non-empty list")
    info = record.get("info") or {}
    if not isinstance(info, dict):
        raise NavmemError(f"{where}: field 'info' must be an object")
    text = instruction["instruction_text"]
    d = {"episode_id": episode_id, "scene_id": _field(record, "scene_id", where),
         "start_position": _field(record, "start_position", where),
         "start_rotation": _field(record, "start_rotation", where),
         "goals": [{"position": g.get("position") if isinstance(g, dict) else None,
                    "radius": g.get("radius", 3.0) if isinstance(g, dict) else None,
                    "instruction": text if len(goals) == 1 else ""} for g in goals],
         "instruction": text, "reference_path": record.get("reference_path") or [],
         "geodesic_distance": info.get("geodesic_distance", 0.0) or 0.0}
    return Episode.from_dict(d, source=where)


def tokenize(text: str) -> list[str]:
    """Lower-case words and punctuation, as VLN-CE's vocabulary splits instructions."""
    return re.findall(r"[a-z0-9]+|[^\sa-z0-9]", text.lower())


def build_vocab(texts: Sequence[str]) -> list[str]:
    """A ``word_list`` for `texts`: padding and unknown first, then every word in sorted order."""
    return [PAD, UNK] + sorted({w for t in texts for w in tokenize(t)})


def token_ids(text: str, word_list: Sequence[str]) -> list[int]:
    """The ids of `text`'s words in `word_list` (unknown words map to ``<unk>`` when the list has it)."""
    index = {w: i for i, w in enumerate(word_list)}
    unk = index.get(UNK, 1)
    return [index.get(w, unk) for w in tokenize(text)]


def from_episode(episode: Episode, index: int, rxr: bool, word_list: Sequence[str]) -> dict[str, Any]:
    """A navmem Episode as a record with exactly VLN-CE's published fields (R2R, or RxR with `rxr`)."""
    instruction: dict[str, Any] = {"instruction_text": episode.instruction,
                                   "instruction_tokens": token_ids(episode.instruction, word_list)}
    if rxr:
        instruction = {"instruction_id": str(index), "instruction_text": episode.instruction, "language": "en-US",
                       "annotator_id": "navmem", "edit_distance": 0.0, "timed_instruction": [],
                       "instruction_tokens": [], "split": str(episode.info.get("split", ""))}
    return {
        "episode_id": episode.episode_id,
        "trajectory_id": int(index),
        "scene_id": episode.scene_id,
        "start_position": list(episode.start_position),
        "start_rotation": list(episode.start_rotation),
        "info": {"geodesic_distance": float(episode.geodesic_distance)},
        "goals": [{"position": list(g.position), "radius": float(g.radius)} for g in episode.goals],
        "reference_path": [list(p) for p in episode.reference_path],
        "instruction": instruction,
    }


def dataset_fields(episodes: Sequence[Episode], rxr: bool) -> dict[str, Any]:
    """The file-level fields of an exported dataset (R2R's ``instruction_vocab``; RxR has none)."""
    return {} if rxr else {"instruction_vocab": {"word_list": build_vocab([e.instruction for e in episodes])}}


def word_list_of(top: dict[str, Any]) -> list[str]:
    """The file's vocabulary (empty when it has none)."""
    vocab = top.get("instruction_vocab") or {}
    words = vocab.get("word_list", []) if isinstance(vocab, dict) else []
    return list(words) if isinstance(words, list) else []
