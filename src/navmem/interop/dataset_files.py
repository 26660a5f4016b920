"""Habitat dataset files on disk: one ``.json.gz``, or a split file with ``content/<scene>.json.gz`` beside it.

Habitat's datasets come two ways. A *single file* holds ``{"episodes": [...], ...}`` with the
dataset-level fields (``instruction_vocab``, ``goals_by_category``, ...) beside the list. A *split*
(ObjectNav, OVON, GOAT-Bench) is a file ``<split>.json.gz`` whose ``episodes`` list is empty, and
a ``content/`` folder beside it with one file per scene, each a single file of its own. VLN-CE adds
a ground-truth file ``<name>_gt.json.gz`` beside the episodes, keyed by episode id.

`read_dataset` returns a `DatasetFiles`: the top-level fields, and one `ContentFile` per file that
holds episodes (the top file itself, or each ``content/`` file), every field kept as read, in order.
`write_dataset` writes one back in the same layout. Floats are written as Python reads them (not
rounded to habitat's five decimals), so what was read comes back with equal JSON values.
"""

from __future__ import annotations

import gzip
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.files import atomic_write_bytes
from navmem.jsonfile import read_json

CONTENT = "content"


@dataclass
class ContentFile:
    """One file's episodes and its other top-level fields (``goals_by_category`` in a content file, say)."""

    name: str  # "" for the top file itself, else the scene's file stem under content/
    episodes: list[dict[str, Any]]
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass
class DatasetFiles:
    """A habitat dataset as files: the top-level fields, the files with episodes, and the ground truth."""

    top: dict[str, Any]  # the top file's fields other than "episodes"
    contents: list[ContentFile]
    split: bool = False  # True: episodes live in content/<scene>.json.gz
    ground_truth: dict[str, Any] | None = None  # VLN-CE's <name>_gt.json.gz, keyed by episode id

    def episodes(self) -> list[tuple[ContentFile, dict[str, Any]]]:
        """Every episode record with the file that holds it, in file order."""
        return [(c, e) for c in self.contents for e in c.episodes]


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".json.gz", ".json"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def _read_object(path: Path, what: str) -> dict[str, Any]:
    data = read_json(path, what)
    if not isinstance(data, dict):
        raise NavmemError(f"{path}: a {what} must be a JSON object, got {type(data).__name__}")
    return data


def _split_episodes(path: Path, data: dict[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    if "episodes" not in data:
        raise NavmemError(f"{path}: no 'episodes' field")
    episodes = data["episodes"]
    if not isinstance(episodes, list) or not all(isinstance(e, dict) for e in episodes):
        raise NavmemError(f"{path}: 'episodes' must be a list of objects")
    return episodes, {k: v for k, v in data.items() if k != "episodes"}


def dataset_file(path: Path) -> Path:
    """The top file of a dataset given as a file or as a folder holding exactly one ``*.json.gz``."""
    path = Path(path)
    if path.is_file():
        return path
    if path.is_dir():
        tops = sorted(p for p in path.glob("*.json*") if not _stem(p).endswith("_gt"))
        if len(tops) == 1:
            return tops[0]
        raise NavmemError(f"{path}: a dataset folder must hold one episodes file (found {len(tops)})")
    raise NavmemError(f"{path}: no such dataset file or folder")


def read_dataset(path: Path) -> DatasetFiles:
    """Read a habitat dataset (module doc); NavmemError naming the file on anything malformed."""
    top_path = dataset_file(Path(path))
    episodes, top = _split_episodes(top_path, _read_object(top_path, "dataset file"))
    content_dir = top_path.parent / CONTENT
    contents = [ContentFile("", episodes, {})]
    split = not episodes and content_dir.is_dir()
    if split:
        contents = []
        for p in sorted(content_dir.glob("*.json*")):
            eps, fields = _split_episodes(p, _read_object(p, "content file"))
            contents.append(ContentFile(_stem(p), eps, fields))
    gt_path = top_path.parent / f"{_stem(top_path)}_gt.json.gz"
    ground_truth = _read_object(gt_path, "ground-truth file") if gt_path.is_file() else None
    return DatasetFiles(top=top, contents=contents, split=split, ground_truth=ground_truth)


def dumps_dataset(payload: dict[str, Any], where: str) -> bytes:
    """Gzipped strict JSON (no NaN), keys in their given order, mtime 0 so the bytes are deterministic."""
    try:
        text = json.dumps(payload, allow_nan=False)
    except ValueError as exc:
        raise NavmemError(f"{where}: a non-finite number cannot be written as JSON ({exc})") from None
    return gzip.compress(text.encode("utf-8"), mtime=0)


def write_dataset(dataset: DatasetFiles, out: Path, name: str) -> Path:
    """Write `dataset` as ``out/<name>.json.gz`` (+ ``content/`` and ``<name>_gt.json.gz``); returns the top file."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    top_path = out / f"{name}.json.gz"
    if dataset.split:
        for content in dataset.contents:
            payload = {"episodes": content.episodes, **content.fields}
            atomic_write_bytes(out / CONTENT / f"{content.name}.json.gz",
                               dumps_dataset(payload, f"{out / CONTENT / content.name}"))
        top = {"episodes": [], **dataset.top}
    else:
        episodes = [e for c in dataset.contents for e in c.episodes]
        top = {"episodes": episodes, **dataset.top}
    if dataset.ground_truth is not None:
        atomic_write_bytes(out / f"{name}_gt.json.gz", dumps_dataset(dataset.ground_truth, f"{name}_gt"))
    atomic_write_bytes(top_path, dumps_dataset(top, str(top_path)))  # the top file last: it marks the dataset whole
    return top_path
