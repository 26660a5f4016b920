"""The hiermem recipes' data: behaviour cloning (plus noise-injected rollouts) cached per house, served in episode chunks.

**Generation** (no ``--data``). For every house of ``data.houses`` the `bc` pipeline's shard
function (`navmem.data.pipelines.bc.generate_shard`: VLMB Stage 1-2 episodes, cross-validated, rolled
out by the shortest-path follower; R-Nav and VLMB instructions) renders at ``data.render_size``
(128, what `navmem eval` renders), then ``data.noisy_rollouts`` more rollouts of every episode in
which a random turn or step replaces the follower's action with probability ``data.noise`` (a
DAgger rollout with a random policy, `navmem.data.pipelines.bc.dagger_shard`): the follower labels
every visited state, so the data shows how to recover from the drift a learned policy makes. Frames
are then resized to the policy's input size with the processor's own resize (so training sees what
evaluation feeds the model) and cached in ``RUN/data/houses/house_NNNNN.npz`` (atomic; a rerun skips
finished houses), ``RUN/data/meta/info.json`` last.

**Serving.** The training loop draws uniform random batches of dataset items. An item here is a
*chunk*: up to ``data.chunk`` samples of one rollout and instruction source, consecutive steps, so
they share their frames; a batch of ``train.batch_size`` chunks encodes each distinct frame once
(the policy's collator deduplicates by ``frame_ids``). So ``train.batch_size`` counts chunks.
"""

from __future__ import annotations

import dataclasses
import io
import json
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navmem.errors import NavmemError
from navmem.files import atomic_write_bytes, atomic_write_json
from navmem.train.chunks import SampleChunks, chunk_items

FORMAT = 2  # 2: samples carry the auxiliary target and semantic-grid labels
NON_STOP = (1, 2, 3)  # MOVE_FORWARD, TURN_LEFT, TURN_RIGHT: a random perturbation never stops


@dataclass(frozen=True)
class HierMemDataConfig:
    """What data the hiermem CPU recipe generates, and how it is served and evaluated."""

    houses: str = "0:200"  # house seeds A:B; seed % 5 == 4 are val_unseen (held-out loss only)
    episodes_per_house: int = 8
    render_size: int = 128
    min_target_pixels: int = 20
    instructions: str = "both"  # rnav | vlmb | both
    cross_validate: bool = True
    noisy_rollouts: int = 1  # extra rollouts per episode with random actions mixed in
    noise: float = 0.25  # probability that a random move replaces the follower's in those
    push_rollouts: int = 0  # extra rollouts per episode with a forward-pushing mover mixed in
    push_noise: float = 0.5  # probability that the pusher replaces the follower's move in those
    chunk: int = 16  # samples per dataset item (one rollout, consecutive steps)
    max_history: int = 0  # frames a sample keeps (0: all); the long-term memory compresses them anyway
    inflection_weight: float = 1.0  # 1 = off; VLN-CE weighting of samples where the label changes
    sources: str = "all"  # instruction sources served: all (what was generated), rnav or vlmb
    serve_noisy: bool = True  # serve the perturbed rollouts (False: the follower's own only)
    seed: int = 0
    workers: int = 2  # generation processes (one simulator each); the data does not depend on it
    # DAgger (navmem.train.recipes.hiermem_dagger): rollouts driven by this checkpoint, labelled by the follower
    dagger_checkpoint: str = ""  # "" = off
    dagger_houses: str = "0:400"  # its train houses are rolled out
    dagger_episodes: int = 2  # fresh episodes sampled per house
    dagger_beta: float = 0.25  # probability that the follower's action replaces the policy's
    dagger_step_cap: int = 150
    dagger_share: float = 0.5  # about this share of the served chunks are DAgger ones
    # the closed-loop evaluation at the end of the run (navmem.eval on val_unseen houses)
    eval_houses: str = "0:100"
    eval_per_house: int = 2
    eval_min_distance: float = 3.0
    eval_workers: int = 2

    def __post_init__(self) -> None:
        from navmem.scene.splits import parse_house_range

        for name in ("houses", "eval_houses"):
            if len(parse_house_range(getattr(self, name))) == 0:
                raise NavmemError(f"data.{name} {getattr(self, name)!r} selects no house")
        for name in ("episodes_per_house", "chunk", "render_size", "eval_workers", "workers"):
            if int(getattr(self, name)) < 1:
                raise NavmemError(f"data.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.noisy_rollouts < 0 or self.eval_per_house < 0 or self.max_history < 0:
            raise NavmemError("data.noisy_rollouts, data.eval_per_house and data.max_history must be >= 0")
        if self.sources not in ("all", "rnav", "vlmb"):
            raise NavmemError(f"data.sources must be all, rnav or vlmb, got {self.sources!r}")
        for name in ("noise", "push_noise", "dagger_beta"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise NavmemError(f"data.{name} must lie in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 <= self.dagger_share < 1.0:
            raise NavmemError(f"data.dagger_share must lie in [0, 1), got {self.dagger_share!r}")
        if self.dagger_checkpoint:
            if int(self.dagger_episodes) < 1 or int(self.dagger_step_cap) < 1:
                raise NavmemError("data.dagger_episodes and data.dagger_step_cap must be >= 1")
            if len(parse_house_range(self.dagger_houses)) == 0:
                raise NavmemError(f"data.dagger_houses {self.dagger_houses!r} selects no house")

    def bc(self) -> Any:
        """The bc pipeline's config."""
        from navmem.data.pipelines.bc import BcConfig

        return BcConfig(seed=self.seed, episodes_per_house=self.episodes_per_house, frame_size=self.render_size,
                        instructions=self.instructions, cross_validate=self.cross_validate,
                        min_target_pixels=self.min_target_pixels)

    def generation_record(self, image_size: int) -> dict[str, Any]:
        """The fields that decide the cached data (the serving and evaluation ones do not)."""
        keep = ("houses", "episodes_per_house", "render_size", "min_target_pixels", "instructions",
                "cross_validate", "noisy_rollouts", "noise", "push_rollouts", "push_noise", "seed")
        return {"format": FORMAT, "image_size": int(image_size), **{k: getattr(self, k) for k in keep}}


# ----------------------------------------------------------------------------- generation
def _random_mover(episode_id: str, seed: int) -> Any:
    """`make_policy` result: uniform random non-stop actions, seeded by the episode id."""
    rng = np.random.default_rng([int(seed), zlib.crc32(episode_id.encode())])

    def act(_obs: Any) -> int:
        return int(NON_STOP[int(rng.integers(len(NON_STOP)))])

    return act


def _forward_pusher(episode_id: str, seed: int) -> Any:
    """`make_policy` result: MOVE_FORWARD 85% of the time, else a random turn (seeded by the episode id).

    Mixed into the follower's rollouts it drives the agent past its goal and into walls, the states
    a behaviour-cloned policy reaches and the follower's own rollouts never show (a trained policy
    pushed on against walls for hundreds of steps; docs/hiermem_runs.md, run 6).
    """
    rng = np.random.default_rng([int(seed), zlib.crc32(episode_id.encode()), 1])

    def act(_obs: Any) -> int:
        return 1 if rng.random() < 0.85 else int(rng.choice((2, 3)))

    return act


def _perturbed_shard(scene: str, episodes: list[Any], bc: Any, sim: Any, mover: Any, noise: float,
                     suffix: str) -> Any:
    """One perturbed rollout per episode, `mover` replacing the follower with probability `noise`; ids end `suffix`."""
    from navmem.data.pipelines.bc import dagger_shard

    shard = dagger_shard(scene, episodes, bc, sim, lambda ep: mover(ep.episode_id, bc.seed), round_index=1,
                         p=1.0 - noise)
    for row in shard.episodes + shard.samples + shard.steps:
        row["episode_id"] = row["episode_id"].replace("_r1", suffix)
    for row in shard.samples:
        row["sample_id"] = row["sample_id"].replace("_r1_", suffix + "_")
    shard.frames = {k.replace("_r1", suffix): v for k, v in shard.frames.items()}
    return shard


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, size, size, 3) uint8 with the hiermem processor's resize (bilinear, antialiased)."""
    import torch
    import torch.nn.functional as F

    if frames.shape[1] == size and frames.shape[2] == size:
        return frames
    t = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 255.0
    t = F.interpolate(t, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    return (t.clamp(0, 1) * 255.0).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()


def house_shard(house: int, config: HierMemDataConfig, image_size: int, sim: Any) -> dict[str, Any]:
    """One house's rows and frames: the follower's rollouts and the noisy ones (module doc)."""
    from navmem.data.loaders.imitation import ShardReader
    from navmem.data.pipelines.bc import bc_episodes, generate_shard
    from navmem.scene.house import scene_id_for_seed

    scene = scene_id_for_seed(int(house))
    bc = config.bc()
    shards = [generate_shard(scene, bc, sim)]
    episodes = bc_episodes(ShardReader(shards), scene) if shards[0].episodes else []
    perturbed = [("n", r, config.noise, _random_mover) for r in range(config.noisy_rollouts)]
    perturbed += [("p", r, config.push_noise, _forward_pusher) for r in range(config.push_rollouts)]
    for tag, r, noise, mover in perturbed:
        if not episodes:
            break
        # DAgger's round r + 1 with p = 1 - noise draws beta = (1 - noise) ** (r + 1); one round at
        # beta = 1 - noise each is what we want, so every perturbed round is "round 1" of its own seed.
        offset = 1000 * (r + 1) + (500 if tag == "p" else 0)
        shards.append(_perturbed_shard(scene, episodes, dataclasses.replace(bc, seed=bc.seed + offset), sim,
                                       mover, noise, f"_{tag}{r + 1}"))
    samples = [r for s in shards for r in s.samples]
    rows = [r for s in shards for r in s.episodes]
    frames = {k: resize_frames(np.asarray(v), image_size) for s in shards for k, v in s.frames.items()}
    return {"samples": samples, "episodes": [_plain(r) for r in rows], "frames": frames,
            "rejected": {k: int(v) for s in shards for k, v in s.rejected.items()}}


def _plain(row: dict[str, Any]) -> dict[str, Any]:
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()}


def _house_path(root: Path, house: int) -> Path:
    """Where the cache under `root` keeps house `house`."""
    return root / "houses" / f"house_{house:05d}.npz"


def _write_house(path: Path, shard: dict[str, Any]) -> None:
    """One npz (frames + the rows as JSON), written under a temporary name and renamed."""
    arrays = {f"frames/{k}": v for k, v in shard["frames"].items()}
    meta = json.dumps({"samples": shard["samples"], "episodes": shard["episodes"], "rejected": shard["rejected"]})
    buf = io.BytesIO()
    np.savez(buf, meta=np.frombuffer(meta.encode(), dtype=np.uint8), **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _read_house(path: Path) -> dict[str, Any]:
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            meta["frames"] = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("frames/")}
    except (OSError, ValueError, KeyError, zlib.error) as exc:
        raise NavmemError(f"{path}: unreadable cached house ({type(exc).__name__}); delete it to regenerate") from None
    return meta


def generate_cache(config: HierMemDataConfig, image_size: int, root: Path, log: Any = None) -> Path:
    """Generate (or finish) the cached data of `config` under `root`; returns `root`."""
    from navmem.scene.splits import parse_house_range

    root = Path(root)
    record = config.generation_record(image_size)
    if finished_record(root, record, "cached data of another data config"):
        return root
    houses = list(parse_house_range(config.houses))
    cache_houses(root, record, houses, _house_task, lambda h: (h, config, int(image_size)), config, log, "hiermem data")
    counts = {"episodes": 0, "samples": 0, "frames": 0}
    for house in houses:
        shard = _read_house(_house_path(root, house))
        counts["episodes"] += len(shard["episodes"])
        counts["samples"] += len(shard["samples"])
        counts["frames"] += sum(len(v) for v in shard["frames"].values())
    atomic_write_json(root / "meta" / "info.json", {"generation": record, "houses": houses, "counts": counts})
    return root


def finished_record(root: Path, record: dict[str, Any], other: str) -> bool:
    """Whether `root` holds a finished cache of `record`; NavmemError (saying `other`) for a cache of another."""
    info = Path(root) / "meta" / "info.json"
    if not info.is_file():
        return False
    if json.loads(info.read_text()).get("generation") != record:
        raise NavmemError(f"{root}: {other}; choose a new --out")
    return True


def cache_houses(root: Path, record: dict[str, Any], houses: Sequence[int], task_fn: Any, payload: Any,
                 config: HierMemDataConfig, log: Any, label: str) -> None:
    """Write every house of `houses` not cached yet under `root` (``task_fn(sim, payload(house))`` in workers).

    ``meta/generation.json`` is written first and checked on a rerun, so a half-made cache of another
    record is refused instead of being finished with other data.
    """
    from navmem.scene.house import scene_id_for_seed
    from navmem.sim.embedded import embedded_factory
    from navmem.workers import EngineConfig, Task, run_tasks

    for sub in ("houses", "meta"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    gen = root / "meta" / "generation.json"
    if gen.is_file() and json.loads(gen.read_text()) != record:
        raise NavmemError(f"{root}: a half-made cache of another config; choose a new --out")
    atomic_write_json(gen, record)
    todo = [h for h in houses if not _house_path(root, h).is_file()]
    done = [len(houses) - len(todo)]

    def write(task: Any, shard: dict[str, Any]) -> bool:
        _write_house(_house_path(root, task.payload[0]), shard)
        done[0] += 1
        if log is not None and done[0] % 25 == 0:
            log(f"{label}: {done[0]}/{len(houses)} houses")
        return True

    tasks = [Task(f"house_{h:05d}", scene_id_for_seed(h), payload(h)) for h in todo]
    engine = EngineConfig(workers=max(1, min(int(config.workers), len(tasks))))
    run_tasks(tasks, task_fn, embedded_factory(config.bc().sim_config()), engine, write)


def _house_task(sim: Any, payload: tuple[int, HierMemDataConfig, int]) -> dict[str, Any]:
    """The worker side of `generate_cache`: one house's shard (module-level, so it pickles)."""
    house, config, image_size = payload
    return house_shard(house, config, image_size, sim)


def is_cache(root: Path) -> bool:
    """Whether `root` is a finished cache of `generate_cache` (its info.json has the generation record)."""
    info = Path(root) / "meta" / "info.json"
    try:
        return info.is_file() and "generation" in json.loads(info.read_text()) and (Path(root) / "houses").is_dir()
    except (OSError, ValueError):
        return False


class ChainedReader:
    """Several readers as one: their samples and episodes concatenated, frames from whichever holds the rollout."""

    def __init__(self, readers: Sequence[Any]) -> None:
        """`readers` with disjoint rollout ids (`CachedReader`s of the bc and the DAgger caches)."""
        self.readers = list(readers)
        self.samples = [r for reader in self.readers for r in reader.samples]
        self.episodes = [r for reader in self.readers for r in reader.episodes]
        self._owner: dict[str, Any] = {}
        for reader in self.readers:
            for row in reader.episodes:
                if row["episode_id"] in self._owner:
                    raise NavmemError(f"rollout {row['episode_id']!r} is in two of the chained datasets")
                self._owner[row["episode_id"]] = reader

    def frames(self, episode_id: str, indices: Sequence[int]) -> np.ndarray:
        """Frames `indices` of one rollout."""
        if episode_id not in self._owner:
            raise NavmemError(f"no frames for episode {episode_id!r}")
        return self._owner[episode_id].frames(episode_id, indices)


class CachedReader:
    """The imitation reader protocol (samples, episodes, frames) over cached houses, all in memory."""

    def __init__(self, root: Path, image_size: int | None = None) -> None:
        """Every house listed in ``meta/info.json``; frames resized to `image_size` when it is not the cached size
        (another run's cache at another policy size: resized from the cached frames, not from the renders)."""
        info = json.loads((Path(root) / "meta" / "info.json").read_text())
        stored = int(info.get("generation", {}).get("image_size", 0))
        self.samples: list[dict[str, Any]] = []
        self.episodes: list[dict[str, Any]] = []
        self._frames: dict[str, np.ndarray] = {}
        for house in info["houses"]:
            shard = _read_house(_house_path(Path(root), int(house)))
            self.samples.extend(shard["samples"])
            self.episodes.extend(shard["episodes"])
            if image_size is not None and int(image_size) != stored:
                shard["frames"] = {k: resize_frames(v, int(image_size)) for k, v in shard["frames"].items()}
            self._frames.update(shard["frames"])

    def frames(self, episode_id: str, indices: Sequence[int]) -> np.ndarray:
        """Frames `indices` of one rollout."""
        if episode_id not in self._frames:
            raise NavmemError(f"no frames for episode {episode_id!r}")
        return self._frames[episode_id][list(indices)]


# ----------------------------------------------------------------------------- serving
def episode_chunks(samples: Any, chunk: int) -> SampleChunks:
    """Chunks of up to `chunk` consecutive samples of one rollout and instruction source (module doc);
    `samples` an `ImitationDataset`."""
    groups: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for i, row in enumerate(samples.rows):
        source = row["sample_id"].rsplit("_", 2)[-2]  # "<episode>_<source>_<step>"
        groups.setdefault((row["episode_id"], source), []).append((int(row["memory"][-1]), i))
    return SampleChunks(samples, chunk_items(groups, chunk))
