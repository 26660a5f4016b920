"""Features of a frozen vision tower, computed once per frame and stored beside the frames.

A frozen tower gives the same features for a frame at every epoch, so computing them again is
wasted time: `build_feature_cache` runs the tower once over every (episode_id, frame) asked for and
writes the results under ``root/<spec.key()>-<frames>/``: the key is a hash of a `FeatureSpec` (the
tower's content hash, what the features are, the frame size, their shape), so another tower or
encoder is another directory and a cache is never read for features it does not hold; ``<frames>``
(8 hex chars, `frames_key`) hashes the frame set, so runs of one data directory that serve different
frames (other instruction sources, history lengths, memory settings) each get a cache and never
refuse one another. A build whose frames a finished cache of the same spec already holds opens that
one instead (nothing recomputed). `navmem.policies.feature_caches` reads several caches as one.

    root/<key>-<frames>/plan.json         spec, frame order, shard and batch sizes (written first)
    root/<key>-<frames>/shard-00000.npy   float32 (rows, *shape): the features of `shard_frames` frames
    root/<key>-<frames>/...
    root/<key>-<frames>/manifest.json     the plan plus each shard's size and sha256 (written last)
    root/.<key>-<frames>.lock             held while a process builds that directory
    root/<key>/                           a finished cache written before the frame hash was in the
                                          name: still read (reused like the others), never written

Frames are put in one canonical order (episode ids sorted, frames sorted) and shard k holds rows
[k * shard_frames, (k + 1) * shard_frames) of it; the index (episode_id, frame) -> (shard, row)
follows from the order the manifest records. Each shard is encoded in fixed batches from its own
first row and written atomically, so a build killed at any moment resumes at the first missing
shard and ends with files byte-identical to an uninterrupted build. The manifest's presence means
the cache is complete; `FeatureCache.open` checks each shard's size at once (truncation) and its
sha256 once per process before first use, and reads shards memory-mapped: caches can be larger than
memory.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from navmem.errors import NavmemError
from navmem.files import atomic_target, atomic_write_json, file_lock
from navmem.policies.loading import file_sha256

FORMAT = 1
MANIFEST = "manifest.json"
PLAN = "plan.json"
REBUILD = "delete the directory to rebuild"
# (path, size, mtime_ns) of shards whose sha256 this process has checked: hashing GBs once is enough
_VERIFIED: set[tuple[str, int, int]] = set()


@dataclass(frozen=True)
class FeatureSpec:
    """What a cache holds: features of tower `backbone_sha256`, made by `encoder`, of `frame_size` frames."""

    backbone_sha256: str  # content hash of the tower's model.safetensors
    encoder: str  # what the features are, e.g. "hiermem/siglip hidden_states[-1]"
    frame_size: tuple[int, int]  # (H, W) of the frames handed to `encode`
    shape: tuple[int, ...]  # one frame's feature shape

    def __post_init__(self) -> None:
        """Lists become tuples (a spec read back from JSON equals the one written); bad values are refused."""
        object.__setattr__(self, "frame_size", tuple(int(v) for v in self.frame_size))
        object.__setattr__(self, "shape", tuple(int(v) for v in self.shape))
        if not self.backbone_sha256 or not self.encoder:
            raise NavmemError(f"feature spec needs a backbone sha256 and an encoder name, got {self}")
        if len(self.frame_size) != 2 or min(self.frame_size) < 1 or not self.shape or min(self.shape) < 1:
            raise NavmemError(f"feature spec: frame_size must be (H, W) and shape positive, got {self}")

    def to_json(self) -> dict[str, Any]:
        """The spec as plain JSON values."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def key(self) -> str:
        """16 hex chars of sha256 over the spec's canonical JSON: the cache's directory name."""
        text = json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def canonical_frames(episodes: Sequence[tuple[str, Sequence[int]]]) -> list[list[Any]]:
    """[[episode_id, [frames]]] sorted by id, frames sorted and unique, repeated ids merged, empty ones dropped."""
    merged: dict[str, set[int]] = {}
    for episode_id, frames in episodes:
        if not isinstance(episode_id, str):
            raise NavmemError(f"feature cache: episode ids must be strings, got {episode_id!r}")
        indices = merged.setdefault(episode_id, set())
        for f in frames:
            if int(f) != f or f < 0:
                raise NavmemError(f"feature cache: frame {f!r} of episode {episode_id!r} is not an index >= 0")
            indices.add(int(f))
    return [[e, sorted(merged[e])] for e in sorted(merged) if merged[e]]


def frames_key(order: list[list[Any]]) -> str:
    """8 hex chars of sha256 over a canonical frame order (`canonical_frames`): the frame set's part of a name."""
    text = json.dumps(order, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]


def _keys(order: list[list[Any]]) -> list[tuple[str, int]]:
    return [(e, f) for e, frames in order for f in frames]


class FeatureCache:
    """A finished cache: `lookup` gives the features of (episode_id, frame) keys, read memory-mapped."""

    def __init__(self, directory: Path, spec: FeatureSpec, manifest: dict[str, Any]) -> None:
        """Use `open` (or `build_feature_cache`), which check the manifest first."""
        self.directory, self.spec = Path(directory), spec
        self.shards: list[dict[str, Any]] = manifest["shards"]
        self.shard_frames = int(manifest["shard_frames"])
        self._rows = {key: row for row, key in enumerate(_keys(manifest["episodes"]))}
        self._maps: dict[int, np.ndarray] = {}

    @classmethod
    def open(cls, root: str | Path, spec: FeatureSpec,
             episodes: Sequence[tuple[str, Sequence[int]]] | None = None) -> FeatureCache:
        """The finished cache of `spec` under `root` that holds the frames of `episodes` (its own directory or a
        finished cache of more frames); without `episodes`, the one finished cache of `spec` there (several are
        refused, listed). NavmemError naming what is missing, unfinished, of another backbone (both hashes) or
        truncated."""
        root = Path(root)
        if episodes is not None:
            order = canonical_frames(episodes)
            cache = _holding(root, spec, order)
            if cache is not None:
                return cache
            own = root / _name(spec, order)
            if own.is_dir():
                raise NavmemError(_unfinished(own))
            raise NavmemError(_missing(root, spec, len(_keys(order))))
        finished = _finished(root, spec)
        if len(finished) > 1:
            names = ", ".join(c.directory.name for c in finished)
            raise NavmemError(f"{len(finished)} feature caches of backbone {spec.backbone_sha256} under {root} "
                              f"({names}), each of other frames; name the frames (episodes=...) to open one")
        if finished:
            return finished[0]
        unfinished = _candidates(root, spec)
        raise NavmemError(_unfinished(unfinished[0]) if unfinished else _missing(root, spec))

    @classmethod
    def _open_directory(cls, directory: Path, spec: FeatureSpec) -> FeatureCache:
        """The finished cache in `directory`, its manifest checked against `spec` and its shards' sizes."""
        path = directory / MANIFEST
        manifest = _read_json(path)
        _check_spec(path, manifest, spec)
        cache = cls(directory, spec, manifest)
        for shard in cache.shards:
            cache._check_size(shard)
        return cache

    def __len__(self) -> int:
        """The number of frames the cache holds."""
        return len(self._rows)

    def __contains__(self, key: object) -> bool:
        """Whether (episode_id, frame) is cached."""
        return isinstance(key, tuple) and key in self._rows

    def __getstate__(self) -> dict[str, Any]:
        """Pickled for data-loader workers without the memory maps, which each process opens again."""
        return {**self.__dict__, "_maps": {}}

    def lookup(self, keys: Sequence[tuple[str, int]]) -> torch.Tensor:
        """The features of `keys`, (n, *shape) float32 in their order; NavmemError naming a key not cached."""
        rows = np.empty(len(keys), dtype=np.int64)
        for i, (episode_id, frame) in enumerate(keys):
            row = self._rows.get((episode_id, int(frame)))
            if row is None:
                raise NavmemError(f"feature cache {self.directory} has no frame {frame} of episode {episode_id!r}; "
                                  "it was built for other frames (build the cache of the frames served)")
            rows[i] = row
        out = np.empty((len(keys), *self.spec.shape), dtype=np.float32)
        shard_of = rows // self.shard_frames
        for k in np.unique(shard_of):
            where = np.nonzero(shard_of == k)[0]
            out[where] = self._shard(int(k))[rows[where] - k * self.shard_frames]
        return torch.from_numpy(out)

    # ----------------------------------------------------------------------------------- shards
    def _check_size(self, shard: dict[str, Any]) -> None:
        path = self.directory / shard["file"]
        size = path.stat().st_size if path.is_file() else None
        if size != shard["bytes"]:
            found = "missing" if size is None else f"{size} bytes, the manifest says {shard['bytes']}"
            raise NavmemError(f"feature cache shard {path}: {found} (truncated or damaged); {REBUILD}")

    def _shard(self, k: int) -> np.ndarray:
        """Shard k memory-mapped, its sha256 checked the first time this process uses it."""
        if k not in self._maps:
            shard = self.shards[k]
            path = self.directory / shard["file"]
            self._check_size(shard)
            stat = path.stat()
            mark = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
            if mark not in _VERIFIED:
                if file_sha256(path) != shard["sha256"]:
                    raise NavmemError(f"feature cache shard {path} is damaged (its sha256 differs from the "
                                      f"manifest's); {REBUILD}")
                _VERIFIED.add(mark)
            self._maps[k] = np.load(path, mmap_mode="r", allow_pickle=False)
        return self._maps[k]


def _read_json(path: Path) -> dict[str, Any]:
    try:
        payload = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{path}: not a feature-cache file ({exc}); {REBUILD}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or "spec" not in payload:
        raise NavmemError(f"{path}: not a feature-cache file of format {FORMAT}; {REBUILD}")
    return payload


def _check_spec(path: Path, saved: dict[str, Any], spec: FeatureSpec) -> None:
    """Refuse a directory whose recorded spec is not `spec`, naming both tower hashes when they differ."""
    theirs = saved["spec"]
    if theirs.get("backbone_sha256") != spec.backbone_sha256:
        raise NavmemError(f"{path}: features of backbone sha256 {theirs.get('backbone_sha256')}, but this spec's "
                          f"backbone is {spec.backbone_sha256}; another backbone needs its own cache")
    if theirs != spec.to_json():
        diff = [f"{k} {theirs.get(k)!r} != {v!r}" for k, v in spec.to_json().items() if theirs.get(k) != v]
        raise NavmemError(f"{path}: a cache of another spec ({'; '.join(diff)}); {REBUILD}")


def _name(spec: FeatureSpec, order: list[list[Any]]) -> str:
    """The directory of `spec`'s cache of the frames `order`."""
    return f"{spec.key()}-{frames_key(order)}"


def _candidates(root: Path, spec: FeatureSpec) -> list[Path]:
    """Every cache directory of `spec` under `root`, finished or not (and one of the older unhashed name)."""
    if not root.is_dir():
        return []
    legacy = [root / spec.key()] if (root / spec.key()).is_dir() else []
    return legacy + sorted(p for p in root.glob(f"{spec.key()}-*") if p.is_dir())


def _finished(root: Path, spec: FeatureSpec) -> list[FeatureCache]:
    """The finished caches of `spec` under `root`, each checked (another backbone's manifest is refused)."""
    return [FeatureCache._open_directory(d, spec) for d in _candidates(root, spec) if (d / MANIFEST).is_file()]


def _holding(root: Path, spec: FeatureSpec, order: list[list[Any]]) -> FeatureCache | None:
    """The finished cache of `spec` under `root` that holds every frame of `order`: its own directory, else the
    smallest cache of more frames (a run serving a subset shares it); None when there is none."""
    keys = _keys(order)
    own = root / _name(spec, order)
    if (own / MANIFEST).is_file():
        cache = FeatureCache._open_directory(own, spec)
        if not all(key in cache for key in keys):  # 8 hex chars of two frame sets agreeing: never in practice
            raise NavmemError(f"feature cache {own} holds other frames than its name says; {REBUILD}")
        return cache
    holders = [c for c in _finished(root, spec) if all(key in c for key in keys)]
    return min(holders, key=len) if holders else None


def _unfinished(directory: Path) -> str:
    return f"feature cache {directory} is unfinished (no {MANIFEST}); rerun the build to finish it"


def _missing(root: Path, spec: FeatureSpec, frames: int | None = None) -> str:
    """The message for a cache not there, naming the towers whose caches `root` does hold."""
    others = []
    if root.is_dir():
        for manifest in sorted(root.glob(f"*/{MANIFEST}")):
            try:
                saved = json.loads(manifest.read_text())["spec"]
            except (OSError, ValueError, KeyError, TypeError):
                continue
            if saved.get("encoder") == spec.encoder and saved.get("backbone_sha256") != spec.backbone_sha256:
                others.append(str(saved.get("backbone_sha256")))
    held = f"; it holds features of other backbones ({', '.join(others)})" if others else ""
    what = "" if frames is None else f" holding these {frames} frames"
    return (f"no feature cache of backbone {spec.backbone_sha256} ({spec.encoder}){what} under {root}{held}; "
            "build it first")


# ----------------------------------------------------------------------------------- building
def build_feature_cache(
    root: str | Path,
    spec: FeatureSpec,
    episodes: Sequence[tuple[str, Sequence[int]]],
    frames_of: Callable[[str, list[int]], np.ndarray],
    encode: Callable[[np.ndarray], torch.Tensor],
    batch: int = 64,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    shard_frames: int = 2048,
) -> FeatureCache:
    """Compute and store `encode(frames)` for every frame of `episodes` under ``root/<spec.key()>-<frames>/``
    (see the module docstring); resumes an unfinished build, and opens without recomputing anything a finished
    cache of `spec` under `root` that holds every frame asked for (this frame set's own, or one of more frames).

    `frames_of(episode_id, frames)` gives (n, H, W, 3) uint8; `encode` maps those to (n, *spec.shape) float32
    and runs under `torch.inference_mode()`.
    """
    if batch < 1 or shard_frames < 1:
        raise NavmemError(f"feature cache: batch and shard_frames must be >= 1, got {batch} and {shard_frames}")
    root = Path(root)
    order = canonical_frames(episodes)
    cache = _holding(root, spec, order)
    if cache is not None:
        return cache
    directory = root / _name(spec, order)
    plan = {"format": FORMAT, "spec": spec.to_json(), "shard_frames": shard_frames, "batch": batch,
            "episodes": order}
    root.mkdir(parents=True, exist_ok=True)
    with file_lock(root / f".{directory.name}.lock", f"another process is building the feature cache {directory}"):
        if (directory / MANIFEST).is_file():  # finished by another process since the look above
            return FeatureCache._open_directory(directory, spec)
        _start(directory, plan, spec, log)
        keys = _keys(order)
        n_shards = -(-len(keys) // shard_frames)
        files = [f"shard-{k:05d}.npy" for k in range(n_shards)]
        sizes = [min(shard_frames, len(keys) - k * shard_frames) for k in range(n_shards)]
        done = {k for k in range(n_shards) if _complete(directory / files[k], sizes[k], spec)}
        if done and log is not None:
            log(f"feature cache {directory}: resuming, {len(done)} of {n_shards} shards already written")
        from tqdm import tqdm

        bar = tqdm(total=len(keys), desc=f"features {spec.key()}", unit="frame", disable=not progress,
                   initial=sum(sizes[k] for k in done), dynamic_ncols=True)
        with bar:
            for k in range(n_shards):
                if k in done:
                    continue
                rows = keys[k * shard_frames:(k + 1) * shard_frames]
                features = np.concatenate([_encode(rows[i:i + batch], spec, frames_of, encode)
                                           for i in range(0, len(rows), batch)], axis=0)
                with atomic_target(directory / files[k]) as tmp, open(tmp, "wb") as fh:
                    np.save(fh, features, allow_pickle=False)
                bar.update(len(rows))
        shards = [{"file": name, "rows": sizes[k],
                   "bytes": (directory / name).stat().st_size, "sha256": file_sha256(directory / name)}
                  for k, name in enumerate(files)]
        atomic_write_json(directory / MANIFEST, {**plan, "frames": len(keys), "shards": shards})
        return FeatureCache._open_directory(directory, spec)


def _start(directory: Path, plan: dict[str, Any], spec: FeatureSpec, log: Callable[[str], None] | None) -> None:
    """Write the plan, or keep it when an unfinished build of the same plan is there; a build of another plan
    (other frames, shard or batch size: other bytes) is discarded, it being only a partial cache."""
    if (directory / PLAN).is_file():
        saved = _read_json(directory / PLAN)
        _check_spec(directory / PLAN, saved, spec)
        if saved == plan:
            for stale in directory.glob(".*.tmp"):  # what a killed writer left before its rename
                stale.unlink(missing_ok=True)
            return
        if log is not None:
            log(f"feature cache {directory}: an unfinished build of other frames is discarded")
        for old in directory.iterdir():
            old.unlink()
    atomic_write_json(directory / PLAN, plan)


def _complete(path: Path, rows: int, spec: FeatureSpec) -> bool:
    """Whether shard `path` was written whole for `rows` frames (written atomically, so present means whole)."""
    if not path.is_file():
        return False
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError):
        return False
    return arr.dtype == np.float32 and arr.shape == (rows, *spec.shape)


def _encode(keys: list[tuple[str, int]], spec: FeatureSpec, frames_of: Callable[[str, list[int]], np.ndarray],
            encode: Callable[[np.ndarray], torch.Tensor]) -> np.ndarray:
    """The features of one batch of keys (frames fetched per episode, in order), checked against the spec."""
    parts, i = [], 0
    while i < len(keys):
        j = i
        while j < len(keys) and keys[j][0] == keys[i][0]:
            j += 1
        frames = [f for _, f in keys[i:j]]
        got = np.asarray(frames_of(keys[i][0], frames))
        if got.dtype != np.uint8 or got.shape != (len(frames), *spec.frame_size, 3):
            raise NavmemError(f"feature cache: frames_of({keys[i][0]!r}, ...) gave {got.dtype} {got.shape}, expected "
                              f"uint8 {(len(frames), *spec.frame_size, 3)}")
        parts.append(got)
        i = j
    with torch.inference_mode():
        out = encode(np.concatenate(parts, axis=0))
    if isinstance(out, torch.Tensor):
        out = out.detach().to("cpu", torch.float32).numpy()
    feats = np.asarray(out, dtype=np.float32)
    if feats.shape != (len(keys), *spec.shape):
        raise NavmemError(f"feature cache: encode gave features of shape {feats.shape}, the spec says "
                          f"{(len(keys), *spec.shape)}")
    if not np.isfinite(feats).all():
        raise NavmemError(f"feature cache: encode gave non-finite features for episode {keys[0][0]!r}")
    return np.ascontiguousarray(feats, dtype=np.float32)
