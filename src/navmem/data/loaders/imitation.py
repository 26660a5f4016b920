"""Imitation samples for training: a torch Dataset, an episode-grouped batch sampler, a frame-deduplicating collator.

**Frames are shared.** Every sample of an episode sees a prefix of the same frame list (frames
0..t at step t), and a bc dataset holds two samples per step when it keeps both instructions. So a
batch drawn from few episodes needs few distinct frames, and the vision tower, which dominates the
cost of a step, runs once per distinct frame. Every frame carries a stable id (episode_id, frame
index) to dedup on; `collate_imitation` does it, and a policy's own collator may do the same.

- `ImitationDataset(reader)`: item i is one sample: `frames` (a list of (H, W, 3) uint8 arrays,
  oldest first, the current frame last), `frame_ids`, `instruction`, `action` (the expert label),
  `step`, `inflection`, `weight` (inflection weighting, `navmem.data.pipelines.imitation`), `episode_id`,
  `sample_id`. A small per-dataset cache keeps the decoded frames of the last few episodes, so the
  samples of one batch decode each frame once (per DataLoader worker).
- `EpisodeBatchSampler`: a batch sampler whose epoch e is a fixed function of (seed, e): each
  episode's samples are shuffled and cut into chunks of about batch_size / episodes_per_batch, the
  chunks shuffled, and the stream of chunks cut into batches. A batch therefore spans about
  `episodes_per_batch` episodes (one more where a chunk is split across two batches, more only
  where episodes are shorter than a chunk), consecutive batches are not from the same episodes, and
  every sample appears once per epoch. Its position is (epoch, offset = batches already consumed in
  that epoch); the training loop records the batches it consumed and, on resume, calls
  `set_position(epoch, offset)`, after which iteration yields exactly the batches an uninterrupted
  run had left.
- `ShardReader`: the reader protocol over in-memory `Shard`s (DAgger rounds before they are stored);
  `ChainedReader` serves several readers as one (DAgger aggregates every round's data).

**Reader**: anything with `samples`, `episodes` (pyarrow tables or lists of row dicts) and
`frames(episode_id, indices)`, e.g. `navmem.data.store.dataset.open_dataset(root)`.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset, Sampler

from navmem.data.loaders.samples import table_columns
from navmem.data.pipelines.bc import PIPELINE
from navmem.data.pipelines.imitation import inflection_coefficient, inflection_weights
from navmem.data.store.shard import Shard
from navmem.errors import NavmemError

FrameId = tuple[str, int]
_FIELDS = ("sample_id", "episode_id", "pipeline", "instruction", "memory_frames", "target_action", "extra_json")


class ShardReader:
    """The sample-reader protocol over shards held in memory."""

    def __init__(self, shards: Sequence[Shard]) -> None:
        """Rows of every shard, in order; episode ids must be unique across them."""
        self.samples = [r for s in shards for r in s.samples]
        self.steps = [r for s in shards for r in s.steps]
        self.episodes = [r for s in shards for r in s.episodes]
        self._frames: dict[str, np.ndarray] = {}
        for s in shards:
            for eid, arr in s.frames.items():
                if eid in self._frames:
                    raise NavmemError(f"episode {eid!r} appears in two shards")
                self._frames[eid] = np.asarray(arr)

    def frames(self, episode_id: str, indices: Sequence[int]) -> np.ndarray:
        """Frames `indices` of one episode, (N, H, W, 3) uint8."""
        if episode_id not in self._frames:
            raise NavmemError(f"no frames for episode {episode_id!r}")
        return self._frames[episode_id][list(indices)]


class ChainedReader:
    """Several readers as one (a stored bc dataset plus DAgger rounds: DAgger trains on all of them)."""

    def __init__(self, readers: Sequence[Any]) -> None:
        """Rows of every reader in order; an episode id may live in one reader only."""
        if not readers:
            raise NavmemError("no readers to chain")
        self.readers = list(readers)
        self.samples = [r for rd in self.readers for r in _rows(rd.samples)]
        self.episodes = [r for rd in self.readers for r in _rows(rd.episodes)]
        self.steps = [r for rd in self.readers for r in _rows(rd.steps)]
        self._owner: dict[str, Any] = {}
        for rd in self.readers:
            for row in _rows(rd.episodes):
                eid = str(row["episode_id"])
                if eid in self._owner:
                    raise NavmemError(f"episode {eid!r} appears in two of the chained readers")
                self._owner[eid] = rd

    def frames(self, episode_id: str, indices: Sequence[int]) -> np.ndarray:
        """Frames `indices` of one episode, from the reader that holds it."""
        if episode_id not in self._owner:
            raise NavmemError(f"no episode {episode_id!r} in the chained readers")
        return self._owner[episode_id].frames(episode_id, indices)


def _rows(table: Any) -> list[dict[str, Any]]:
    """Row dicts of a pyarrow table or a list of rows."""
    return table.to_pylist() if hasattr(table, "to_pylist") else list(table)


class ImitationDataset(Dataset):
    """One item per imitation sample (module doc)."""

    def __init__(
        self,
        reader: Any,
        inflection_weight: float | str = 1.0,
        max_history: int | None = None,
        splits: Sequence[str] | None = None,
        pipelines: Sequence[str] = (PIPELINE,),
        sources: Sequence[str] | None = None,
        cache_episodes: int = 8,
    ) -> None:
        """Serve the samples of `pipelines` (and `splits`, instruction `sources`) from `reader`.

        inflection_weight: w for inflection samples (1 = no weighting) or "auto", VLN-CE's inverse
        inflection frequency over the served samples. max_history: keep only the last so many frames.
        """
        if max_history is not None and int(max_history) < 1:
            raise NavmemError(f"max_history must be >= 1 or None, got {max_history!r}")
        if int(cache_episodes) < 1:
            raise NavmemError(f"cache_episodes must be >= 1, got {cache_episodes!r}")
        self.reader = reader
        self.max_history = None if max_history is None else int(max_history)
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()
        self._cache_size = int(cache_episodes)
        cols = table_columns(reader.samples, _FIELDS, "samples")
        split_of: dict[str, str] = {}
        if splits is not None:
            ep = table_columns(reader.episodes, ("episode_id", "split"), "episodes")
            split_of = dict(zip(ep["episode_id"], ep["split"]))
        rows: list[dict[str, Any]] = []
        for i in range(len(cols["sample_id"])):
            if cols["pipeline"][i] not in pipelines:
                continue
            if splits is not None and split_of.get(cols["episode_id"][i]) not in splits:
                continue
            extra = _extra(cols["extra_json"][i], cols["sample_id"][i])
            if extra.get("eval_only"):  # compositions are evaluation-only (Move-to-Anything, Stage 3)
                continue
            if sources is not None and extra.get("instruction_source") not in sources:
                continue
            memory = [int(f) for f in (cols["memory_frames"][i] or [])]
            action = cols["target_action"][i]
            if not memory or action is None or int(action) < 0:
                raise NavmemError(f"sample {cols['sample_id'][i]!r}: an imitation sample needs memory frames "
                                  "and an action label")
            if "inflection" not in extra:
                raise NavmemError(f"sample {cols['sample_id'][i]!r}: extra_json has no inflection flag "
                                  "(not a bc dataset?)")
            rows.append({"sample_id": cols["sample_id"][i], "episode_id": cols["episode_id"][i],
                         "instruction": str(cols["instruction"][i]), "memory": memory, "action": int(action),
                         "inflection": bool(extra["inflection"]),
                         # where the goal is in the current frame (auxiliary targets; older data lacks them)
                         "target_fraction": extra.get("target_fraction"), "target_x": extra.get("target_x"),
                         "category_grid": extra.get("category_grid")})
        if not rows:
            raise NavmemError(f"no imitation samples of pipeline(s) {list(pipelines)} to serve"
                              + (f" in splits {list(splits)}" if splits is not None else ""))
        flags = [r["inflection"] for r in rows]
        if inflection_weight == "auto":
            inflection_weight = inflection_coefficient(flags)
        elif isinstance(inflection_weight, str):
            raise NavmemError(f"inflection_weight must be a number or 'auto', got {inflection_weight!r}")
        self.inflection_weight = float(inflection_weight)
        weights = inflection_weights(flags, self.inflection_weight)
        for r, w in zip(rows, weights):
            r["weight"] = float(w)
        self.rows = rows
        # Decode an episode's frames once, as far as its longest memory reaches.
        self._longest: dict[str, int] = {}
        for r in rows:
            self._longest[r["episode_id"]] = max(self._longest.get(r["episode_id"], 0), max(r["memory"]))

    def __len__(self) -> int:
        """Samples served."""
        return len(self.rows)

    def episode_ids(self) -> list[str]:
        """The episode of every item, in item order (what `EpisodeBatchSampler` groups by)."""
        return [r["episode_id"] for r in self.rows]

    def _episode_frames(self, episode_id: str, upto: int) -> np.ndarray:
        """The episode's decoded frames 0..upto at least, from the cache when it holds them."""
        cached = self._cache.get(episode_id)
        if cached is None or len(cached) <= upto:
            need = max(upto, self._longest.get(episode_id, upto))
            cached = np.asarray(self.reader.frames(episode_id, list(range(need + 1))), dtype=np.uint8)
            self._cache[episode_id] = cached
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        self._cache.move_to_end(episode_id)
        return cached

    def __getitem__(self, index: int) -> dict[str, Any]:
        """frames (list of (H, W, 3) uint8, oldest first), frame_ids, instruction, action, step, weight, ..."""
        if not 0 <= int(index) < len(self.rows):
            raise IndexError(index)
        row = self.rows[int(index)]
        memory = row["memory"] if self.max_history is None else row["memory"][-self.max_history:]
        eid = row["episode_id"]
        frames = self._episode_frames(eid, max(memory))
        return {
            "sample_id": row["sample_id"],
            "episode_id": eid,
            "step": int(memory[-1]),
            "instruction": row["instruction"],
            "action": row["action"],
            "inflection": row["inflection"],
            "weight": row["weight"],
            "frame_ids": [(eid, int(f)) for f in memory],
            "frames": [frames[int(f)] for f in memory],
            "target_fraction": row["target_fraction"],
            "target_x": row["target_x"],
            "category_grid": row["category_grid"],
        }


def _extra(text: str | None, sample_id: str) -> dict[str, Any]:
    if not text:
        return {}
    try:
        value = json.loads(text)
    except ValueError:
        raise NavmemError(f"sample {sample_id!r}: extra_json is not JSON") from None
    if not isinstance(value, dict):
        raise NavmemError(f"sample {sample_id!r}: extra_json is not an object")
    return value


class EpisodeBatchSampler(Sampler[list[int]]):
    """Batches drawn from few episodes, in a seeded order, with a resumable (epoch, offset) position."""

    def __init__(self, episode_ids: Sequence[str], batch_size: int, episodes_per_batch: int = 2, seed: int = 0,
                 drop_last: bool = False) -> None:
        """`episode_ids[i]` is item i's episode (`ImitationDataset.episode_ids()`)."""
        if int(batch_size) < 1:
            raise NavmemError(f"batch_size must be >= 1, got {batch_size!r}")
        if int(episodes_per_batch) < 1:
            raise NavmemError(f"episodes_per_batch must be >= 1, got {episodes_per_batch!r}")
        if not episode_ids:
            raise NavmemError("no samples to draw batches from")
        self.batch_size = int(batch_size)
        self.episodes_per_batch = int(episodes_per_batch)
        self.chunk = max(1, math.ceil(self.batch_size / self.episodes_per_batch))
        self.seed = int(seed)
        self.drop_last = bool(drop_last)
        members: dict[str, list[int]] = {}
        for i, eid in enumerate(episode_ids):
            members.setdefault(str(eid), []).append(i)
        self._episodes = [members[e] for e in sorted(members)]  # sorted: independent of row order
        self._size = len(episode_ids)
        self.epoch = 0
        self.offset = 0

    def batches(self, epoch: int) -> list[list[int]]:
        """Every batch of `epoch`, in order (a pure function of seed and epoch)."""
        rng = np.random.default_rng([self.seed, int(epoch)])
        chunks: list[np.ndarray] = []
        for e in rng.permutation(len(self._episodes)):
            items = np.asarray(self._episodes[int(e)])[rng.permutation(len(self._episodes[int(e)]))]
            chunks.extend(items[s:s + self.chunk] for s in range(0, len(items), self.chunk))
        stream = np.concatenate([chunks[int(c)] for c in rng.permutation(len(chunks))])
        out = [stream[s:s + self.batch_size].tolist() for s in range(0, len(stream), self.batch_size)]
        if self.drop_last and out and len(out[-1]) < self.batch_size:
            out.pop()
        return out

    def batches_per_epoch(self) -> int:
        """How many batches one epoch has."""
        full, rest = divmod(self._size, self.batch_size)
        return full + (1 if rest and not self.drop_last else 0)

    def set_position(self, epoch: int, offset: int) -> None:
        """Continue from batch `offset` of `epoch` (the batches consumed so far in that epoch)."""
        if int(epoch) < 0 or not 0 <= int(offset) <= self.batches_per_epoch():
            raise NavmemError(f"data position (epoch {epoch}, offset {offset}) is out of range: an epoch has "
                              f"{self.batches_per_epoch()} batches")
        self.epoch, self.offset = int(epoch), int(offset)

    def state_dict(self) -> dict[str, int]:
        """The position iteration would continue from (see the module doc for prefetching loaders)."""
        return {"epoch": self.epoch, "offset": self.offset}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Restore a `state_dict`."""
        self.set_position(int(state["epoch"]), int(state["offset"]))

    def __iter__(self) -> Iterator[list[int]]:
        """The rest of the current epoch's batches; afterwards the position is the next epoch's start."""
        epoch, start = self.epoch, self.offset
        for k, batch in enumerate(self.batches(epoch)[start:], start=start + 1):
            self.offset = k
            yield batch
        self.epoch, self.offset = epoch + 1, 0

    def __len__(self) -> int:
        """Batches left in the current epoch."""
        return self.batches_per_epoch() - self.offset


def collate_imitation(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A batch with each distinct frame once.

    frames (F, H, W, 3) uint8 in first-seen order, frame_ids (F ids), history (per sample a
    LongTensor of indices into frames, oldest first), actions (B,), weights (B,), inflections (B,),
    steps (B,), instructions, sample_ids, episode_ids.
    """
    if not items:
        raise NavmemError("cannot collate an empty batch")
    index: dict[FrameId, int] = {}
    frames: list[np.ndarray] = []
    history: list[Tensor] = []
    for it in items:
        slots = []
        for fid, frame in zip(it["frame_ids"], it["frames"]):
            key = (str(fid[0]), int(fid[1]))
            if key not in index:
                index[key] = len(frames)
                frames.append(np.asarray(frame, dtype=np.uint8))
            slots.append(index[key])
        history.append(torch.tensor(slots, dtype=torch.long))
    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        raise NavmemError(f"frames of one batch must share a size, got {sorted(shapes)}")
    return {
        "frames": torch.from_numpy(np.stack(frames)),
        "frame_ids": list(index),
        "history": history,
        "actions": torch.tensor([int(it["action"]) for it in items], dtype=torch.long),
        "weights": torch.tensor([float(it["weight"]) for it in items], dtype=torch.float32),
        "inflections": torch.tensor([bool(it["inflection"]) for it in items], dtype=torch.bool),
        "steps": torch.tensor([int(it["step"]) for it in items], dtype=torch.long),
        "instructions": [it["instruction"] for it in items],
        "sample_ids": [it["sample_id"] for it in items],
        "episode_ids": [it["episode_id"] for it in items],
    }
