"""A per-house cache of imitation rollouts under a run: ``ROOT/houses/house_NNNNN.npz``, ``ROOT/meta/info.json`` last.

`generate_cache` fills it with `navmem.data.pipelines.perturbed.house_shard` for every house of
``config.houses`` on worker processes (one simulator each); each house is one npz (its frames plus its
rows as JSON) written under a temporary name and renamed, so a rerun skips finished houses.
``meta/generation.json`` is written first and checked on a rerun, so a half-made cache of another
record is refused instead of finished with other data. `CachedReader` serves a finished cache as
the imitation reader protocol (samples, episodes, frames), all in memory. The DAgger rounds
(`navmem.data.pipelines.dagger`) cache their rollouts the same way.
"""

from __future__ import annotations

import io
import json
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from navmem.data.pipelines.perturbed import house_shard, resize_frames
from navmem.errors import NavmemError
from navmem.files import atomic_write_bytes, atomic_write_json


def house_path(root: Path, house: int) -> Path:
    """Where the cache under `root` keeps house `house`."""
    return root / "houses" / f"house_{house:05d}.npz"


def write_house(path: Path, shard: dict[str, Any]) -> None:
    """One npz (frames + the rows as JSON), written under a temporary name and renamed."""
    arrays = {f"frames/{k}": v for k, v in shard["frames"].items()}
    meta = json.dumps({"samples": shard["samples"], "episodes": shard["episodes"], "rejected": shard["rejected"]})
    buf = io.BytesIO()
    np.savez(buf, meta=np.frombuffer(meta.encode(), dtype=np.uint8), **arrays)
    atomic_write_bytes(path, buf.getvalue())


def read_house(path: Path) -> dict[str, Any]:
    """A cached house: its samples, episodes, rejections and frames; NavmemError naming an unreadable file."""
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            meta["frames"] = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("frames/")}
    except (OSError, ValueError, KeyError, zlib.error) as exc:
        raise NavmemError(f"{path}: unreadable cached house ({type(exc).__name__}); delete it to regenerate") from None
    return meta


def generate_cache(config: Any, image_size: int, root: Path, log: Any = None) -> Path:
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
        shard = read_house(house_path(root, house))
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
                 config: Any, log: Any, label: str) -> None:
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
    todo = [h for h in houses if not house_path(root, h).is_file()]
    done = [len(houses) - len(todo)]

    def write(task: Any, shard: dict[str, Any]) -> bool:
        write_house(house_path(root, task.payload[0]), shard)
        done[0] += 1
        if log is not None and done[0] % 25 == 0:
            log(f"{label}: {done[0]}/{len(houses)} houses")
        return True

    tasks = [Task(f"house_{h:05d}", scene_id_for_seed(h), payload(h)) for h in todo]
    engine = EngineConfig(workers=max(1, min(int(config.workers), len(tasks))))
    run_tasks(tasks, task_fn, embedded_factory(config.bc().sim_config()), engine, write)


def _house_task(sim: Any, payload: tuple[int, Any, int]) -> dict[str, Any]:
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


class CachedReader:
    """The imitation reader protocol (samples, episodes, frames) over cached houses, all in memory."""

    def __init__(self, root: Path, image_size: int | None = None) -> None:
        """Every house listed in ``meta/info.json``; frames resized to `image_size` when it is not the cached size
        (another run's cache at another policy size: resized from the cached frames, not from the renders)."""
        info = json.loads((Path(root) / "meta" / "info.json").read_text())
        stored = int(info.get("generation", {}).get("image_size", 0))
        self.samples: list[dict[str, Any]] = []
        self.episodes: list[dict[str, Any]] = []
        self.steps: list[dict[str, Any]] = []  # the cache keeps no poses; chained readers ask for them
        self._frames: dict[str, np.ndarray] = {}
        for house in info["houses"]:
            shard = read_house(house_path(Path(root), int(house)))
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
