"""`convert`: episodes between navmem and the habitat formats, losslessly (``navmem convert``'s engine).

Reading a habitat format gives navmem `Episode`s (`read`); each keeps, under ``info["interop"]``,
the record it came from, the file that held it, its ground-truth entry and a digest of the navmem
fields it became. The file-level fields (``instruction_vocab``, ``goals_by_category``, the split's
category maps) travel in a `Source` that a navmem directory stores as ``interop.json`` beside its
``episodes.json.gz``. Writing back to the same format (`write`) gives each record as read when its
navmem fields are unchanged (the digest says so), or the record with navmem's values over the
published fields when they were edited; every other field stays. So read -> navmem -> write gives
equal JSON values, every field present, and the file's own episode ids (navmem's ids are the file's
when those are unique, else the loader's renumbering: the position in the dataset).

Writing navmem episodes that came from elsewhere (navmem's own, or another format) builds records
with exactly the published dataclass fields, and the file-level fields the format's readers need.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navmem.episode import Episode, load_episodes, save_episodes
from navmem.errors import NavmemError
from navmem.files import atomic_directory, atomic_write_json
from navmem.interop import goat, objectnav, vlnce
from navmem.interop.dataset_files import ContentFile, DatasetFiles, dataset_file, read_dataset, write_dataset
from navmem.jsonfile import read_json

FORMATS = ("navmem", "vlnce-r2r", "vlnce-rxr", "objectnav", "ovon", "goat")
STASH = "interop"
SIDECAR = "interop.json"
EPISODES_FILE = "episodes.json.gz"
SPLIT_FORMATS = ("objectnav", "ovon", "goat")  # exported as <split>.json.gz + content/<scene>.json.gz


@dataclass
class Source:
    """What a habitat dataset held besides its episodes: enough to write it back as it was."""

    format: str
    name: str  # the top file's stem ("val_unseen", "val_unseen_guide", ...)
    split: bool
    top: dict[str, Any]
    contents: dict[str, dict[str, Any]] = field(default_factory=dict)  # content name -> its fields

    def lookup(self, content: str) -> dict[str, Any]:
        """The fields an episode of `content` resolves its goals in (the content file's, else the top's)."""
        return {**self.top, **self.contents.get(content, {})}


@dataclass
class Converted:
    """Episodes in navmem's form and, when they came from a habitat file, its `Source`."""

    episodes: list[Episode]
    source: Source | None = None


def check_format(name: str) -> str:
    """`name` if it is a known format, else a NavmemError listing them."""
    if name not in FORMATS:
        raise NavmemError(f"unknown format {name!r}; choose one of: {', '.join(FORMATS)}")
    return name


def navmem_digest(episode: Episode) -> str:
    """sha256 of the navmem fields an episode was read as (its id and info left out)."""
    d = episode.to_dict()
    d.pop("info")
    d.pop("episode_id")
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- reading
def _to_episode(fmt: str, record: dict[str, Any], fields: dict[str, Any], eid: str, where: str) -> Episode:
    if fmt in ("vlnce-r2r", "vlnce-rxr"):
        return vlnce.to_episode(record, eid, where)
    if fmt in ("objectnav", "ovon"):
        gbc = fields.get("goals_by_category")
        if not isinstance(gbc, dict):
            raise NavmemError(f"{where}: the file has no 'goals_by_category' object")
        return objectnav.to_episode(record, gbc, eid, where)
    goals = fields.get("goals")
    if not isinstance(goals, dict):
        raise NavmemError(f"{where}: the file has no 'goals' object")
    return goat.to_episode(record, goals, eid, where)


def _episode_ids(records: list[dict[str, Any]]) -> list[str]:
    """The file's own ids when unique, else the loader's renumbering (module doc)."""
    ids = [str(r.get("episode_id", i)) for i, r in enumerate(records)]
    return ids if len(set(ids)) == len(ids) else [str(i) for i in range(len(records))]


def read(path: Path, fmt: str) -> Converted:
    """Episodes of `path` in format `fmt` (module doc); NavmemError naming the file and field on bad input."""
    check_format(fmt)
    path = Path(path)
    if fmt == "navmem":
        return _read_navmem(path)
    files = read_dataset(path)
    top_path = dataset_file(path)
    stem = top_path.name[: -len(".json.gz")] if top_path.name.endswith(".json.gz") else top_path.stem
    source = Source(fmt, stem, files.split, files.top, {c.name: c.fields for c in files.contents if c.name})
    pairs = files.episodes()
    ids = _episode_ids([r for _, r in pairs])
    episodes = []
    for k, ((content, record), eid) in enumerate(zip(pairs, ids)):
        where = f"{top_path if not content.name else top_path.parent / 'content' / content.name}: episodes[{k}]"
        episode = _to_episode(fmt, record, source.lookup(content.name), eid, where)
        gt_key = str(record.get("episode_id", k))
        stash = {"format": fmt, "record": record, "content": content.name, "digest": navmem_digest(episode)}
        if files.ground_truth is not None and gt_key in files.ground_truth:
            stash["ground_truth"] = [gt_key, files.ground_truth[gt_key]]
        episodes.append(dataclasses.replace(episode, info={**episode.info, STASH: stash}))
    return Converted(episodes, source)


def _read_navmem(path: Path) -> Converted:
    file = path / EPISODES_FILE if path.is_dir() else path
    episodes = load_episodes(file)
    sidecar = file.parent / SIDECAR
    source = None
    if sidecar.is_file():
        d = read_json(sidecar, "interop sidecar")
        try:
            source = Source(check_format(d["format"]), str(d["name"]), bool(d["split"]), dict(d["top"]),
                            {str(k): dict(v) for k, v in d.get("contents", {}).items()})
        except (KeyError, TypeError, ValueError) as exc:
            raise NavmemError(f"{sidecar}: malformed interop sidecar ({exc})") from None
    return Converted(episodes, source)


# ----------------------------------------------------------------------------- writing
def _fresh_record(fmt: str, episode: Episode, index: int, source: Source | None) -> dict[str, Any]:
    if fmt in ("vlnce-r2r", "vlnce-rxr"):
        words = vlnce.word_list_of(source.top) if source is not None else []
        return vlnce.from_episode(episode, index, fmt == "vlnce-rxr", words)
    if fmt in ("objectnav", "ovon"):
        return objectnav.from_episode(episode)
    return goat.from_episode(episode)


def _record(fmt: str, episode: Episode, index: int, source: Source | None) -> dict[str, Any]:
    """The record `episode` writes as: as read if unchanged, its edits applied over it, or fresh (module doc)."""
    stash = episode.info.get(STASH)
    if source is None or not isinstance(stash, dict) or stash.get("format") != fmt:
        return _fresh_record(fmt, episode, index, source)
    record = copy.deepcopy(stash["record"])
    if stash.get("digest") != navmem_digest(episode):
        # an edit: what the published fields would be before and after it; only the changes are applied
        content = str(stash.get("content", ""))
        before = _to_episode(fmt, record, source.lookup(content), episode.episode_id, f"episode {episode.episode_id}")
        _apply_changes(record, _fresh_record(fmt, before, index, source), _fresh_record(fmt, episode, index, source))
    return record


def _apply_changes(record: dict[str, Any], before: dict[str, Any], after: dict[str, Any]) -> None:
    """Set in `record` every value where `after` differs from `before` (into nested objects and equal-length lists)."""
    for key, new in after.items():
        old = before.get(key)
        if new == old:
            continue
        here = record.get(key)
        if isinstance(new, dict) and isinstance(old, dict) and isinstance(here, dict):
            _apply_changes(here, old, new)
        elif (isinstance(new, list) and isinstance(old, list) and isinstance(here, list)
              and len(new) == len(old) == len(here) and all(isinstance(x, dict) for x in new + old + here)):
            for h, o, n in zip(here, old, new):
                _apply_changes(h, o, n)
        else:
            record[key] = copy.deepcopy(new)


def _scene_stem(scene_id: str) -> str:
    base = os.path.basename(scene_id)
    for suffix in (".basis.glb", ".glb", ".json"):
        if base.endswith(suffix):
            return base[: -len(suffix)]
    return base


def _fresh_fields(fmt: str, episodes: list[Episode]) -> tuple[dict[str, Any], Callable[[list[Episode]], dict]]:
    """The top file's fields and the per-content-file fields of a fresh export."""
    if fmt in ("vlnce-r2r", "vlnce-rxr"):
        return vlnce.dataset_fields(episodes, fmt == "vlnce-rxr"), lambda eps: {}
    if fmt in ("objectnav", "ovon"):
        ovon = fmt == "ovon"
        return objectnav.category_maps(episodes), lambda eps: {"goals_by_category": objectnav.goals_by_category(eps, ovon)}
    return {}, lambda eps: {"goals": goat.goals_of(eps)}


def to_dataset(converted: Converted, fmt: str) -> tuple[DatasetFiles, str]:
    """The files `converted` writes as in `fmt`, and the top file's name."""
    episodes, source = converted.episodes, converted.source
    same = source is not None and source.format == fmt
    records = [_record(fmt, e, i, source if same else None) for i, e in enumerate(episodes)]
    if fmt in ("vlnce-r2r", "vlnce-rxr") and not same:
        words = vlnce.build_vocab([e.instruction for e in episodes])
        for r, e in zip(records, episodes):
            if fmt == "vlnce-r2r":
                r["instruction"]["instruction_tokens"] = vlnce.token_ids(e.instruction, words)
    fresh_top, content_fields = _fresh_fields(fmt, episodes)
    split = source.split if same else fmt in SPLIT_FORMATS
    groups: dict[str, list[int]] = {}
    for i, e in enumerate(episodes):
        stash = e.info.get(STASH) if same else None
        name = stash.get("content", "") if isinstance(stash, dict) else ""
        groups.setdefault(name or (_scene_stem(e.scene_id) if split else ""), []).append(i)
    contents = []
    for name, idx in groups.items():
        stored = source.contents.get(name) if same and source is not None else None
        fields = stored if stored is not None else (content_fields([episodes[i] for i in idx]) if split else {})
        contents.append(ContentFile(name, [records[i] for i in idx], dict(fields)))
    top = dict(source.top) if same and source is not None else fresh_top
    if not split and not same:
        top = {**top, **content_fields(episodes)}
    gt = _ground_truth(episodes, fmt)
    name = source.name if same and source is not None else _default_name(episodes)
    return DatasetFiles(top=top, contents=contents, split=split, ground_truth=gt), name


def _ground_truth(episodes: list[Episode], fmt: str) -> dict[str, Any] | None:
    entries = {}
    for e in episodes:
        stash = e.info.get(STASH)
        if isinstance(stash, dict) and stash.get("format") == fmt and "ground_truth" in stash:
            key, value = stash["ground_truth"]
            entries[str(key)] = value
    return entries or None


def _default_name(episodes: list[Episode]) -> str:
    splits = {str(e.info.get("split", "")) for e in episodes} - {""}
    return splits.pop() if len(splits) == 1 else "episodes"


def write(converted: Converted, out: Path, fmt: str) -> Path:
    """Write `converted` as a new directory `out` in format `fmt` (atomic: all of it or nothing); returns `out`."""
    check_format(fmt)
    if not converted.episodes:
        raise NavmemError("no episodes to write")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise NavmemError(f"{out} already exists and is not an empty directory; choose a new output")
    if out.is_dir():
        out.rmdir()
    with atomic_directory(out) as tmp:
        if fmt == "navmem":
            save_episodes(tmp / EPISODES_FILE, converted.episodes)
            if converted.source is not None:
                atomic_write_json(tmp / SIDECAR, dataclasses.asdict(converted.source), indent=None)
        else:
            dataset, name = to_dataset(converted, fmt)
            write_dataset(dataset, tmp, name)
    return out


def convert(src: Path, out: Path, from_format: str, to_format: str) -> Converted:
    """Read `src` as `from_format`, write it to `out` as `to_format`; returns what was read."""
    converted = read(Path(src), check_format(from_format))
    check_format(to_format)
    write(converted, Path(out), to_format)
    return converted
