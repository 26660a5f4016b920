"""DAgger for the hiermem recipes: rollouts driven by a trained checkpoint, labelled by the follower, cached.

A behaviour-cloned policy drifts into states the follower's rollouts never show (it wanders, pushes
into walls, stops short), and its errors compound. DAgger (Ross et al. 2011) rolls the episodes out
with the trained policy itself, mixing in the follower's action with probability ``beta``, and
labels every visited state with the follower's action; training on those states teaches recovery
from exactly the drift that policy makes.

With ``data.dagger_checkpoint`` set, `generate_dagger_cache` samples ``data.dagger_episodes`` fresh
VLMB move-to episodes in every *train* house of ``data.dagger_houses`` (another seed than the
behaviour-cloning episodes), rolls each out once (``data.dagger_step_cap`` steps at most) with the
`hiermem` agent of that checkpoint (`navmem.data.pipelines.bc.dagger_shard`), and caches the houses in
``RUN/dagger/houses`` as `navmem.data.pipelines.house_cache` caches the behaviour-cloning ones (the record names
the checkpoint and a digest of its weights, so another checkpoint never reuses it). Rollout ids end
``_d1``. The recipe serves these chunks beside the behaviour-cloning ones, repeated so that they make
about ``data.dagger_share`` of the items (a few hundred rollouts would vanish among 17,000).

DAgger's later rounds aggregate: ``data.dagger_checkpoint`` may list several checkpoints, comma
separated, one per round in order (round k rolls out checkpoint k on fresh episodes, cached in
``RUN/dagger`` for round 1 and ``RUN/dagger_r<k>`` after, ids ending ``_d<k>``); every round's
rollouts are served together.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.files import atomic_write_json

SEED_OFFSET = 7000  # round k samples its episodes with seed data.seed + this + 100 (k - 1): not the bc episodes
_TAG = re.compile(r"_d\d+$")
_AGENTS: dict[str, Any] = {}  # one loaded policy per worker process and checkpoint


def checkpoint_digest(checkpoint: Path) -> str:
    """sha256 (first 16 hex) over the checkpoint's files, so a cache knows which weights rolled it out."""
    path = Path(checkpoint).resolve()
    if not path.is_dir():
        raise NavmemError(f"data.dagger_checkpoint {checkpoint}: not a checkpoint directory")
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file() and p.suffix in (".safetensors", ".json")):
        h.update(f.relative_to(path).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def dagger_checkpoints(config: Any) -> list[str]:
    """The checkpoints of ``data.dagger_checkpoint``, one per round ("" = none)."""
    return [p.strip() for p in str(config.dagger_checkpoint).split(",") if p.strip()]


def dagger_tag(round_index: int) -> str:
    """The suffix of round `round_index`'s rollout ids."""
    return f"_d{int(round_index)}"


def dagger_root(run_dir: Path, round_index: int) -> Path:
    """Where a run caches round `round_index`'s rollouts."""
    return Path(run_dir) / ("dagger" if round_index == 1 else f"dagger_r{int(round_index)}")


def dagger_record(config: Any, image_size: int, checkpoint: str, round_index: int = 1) -> dict[str, Any]:
    """What decides a round's cache: the checkpoint (path and weights), its houses, episodes and mixing."""
    path = Path(checkpoint).resolve()
    keep = ("dagger_houses", "dagger_episodes", "dagger_beta", "dagger_step_cap", "render_size",
            "min_target_pixels", "cross_validate", "seed")
    record = {"format": 1, "image_size": int(image_size), "checkpoint": str(path),
              "checkpoint_digest": checkpoint_digest(path), **{k: getattr(config, k) for k in keep}}
    if round_index > 1:  # round 1 caches predate rounds; their record stays as it was
        record["round"] = int(round_index)
    return record


def _agent(sim: Any, checkpoint: str) -> Any:
    """The hiermem agent of `checkpoint`, loaded once per worker process."""
    if checkpoint not in _AGENTS:
        from navmem.agents.base import AgentSpec
        from navmem.agents.factory import build_agent

        _AGENTS[checkpoint] = build_agent(AgentSpec("hiermem", checkpoint=checkpoint), sim, 0)
    return _AGENTS[checkpoint]


def dagger_house_shard(house: int, config: Any, image_size: int, sim: Any, checkpoint: str,
                       round_index: int = 1) -> dict[str, Any]:
    """One house's DAgger rollouts (module doc), as `navmem.data.pipelines.perturbed.house_shard` returns them."""
    from navmem.data.pipelines import vlmb
    from navmem.data.pipelines.bc import bc_episode_of_vlmb_row, dagger_shard
    from navmem.data.pipelines.imitation import agent_policy
    from navmem.scene.house import scene_id_for_seed
    from navmem.data.pipelines.perturbed import plain_row, resize_frames

    scene = scene_id_for_seed(int(house))
    bc = dataclasses.replace(config.bc(), seed=int(config.seed) + SEED_OFFSET + 100 * (int(round_index) - 1),
                             episodes_per_house=int(config.dagger_episodes), instructions="rnav",
                             step_cap=int(config.dagger_step_cap))
    episodes = [bc_episode_of_vlmb_row(r) for r in vlmb.generate_shard(scene, bc.vlmb_config(), sim).episodes]
    agent = _agent(sim, str(Path(checkpoint).resolve()))
    tag = dagger_tag(round_index)
    # dagger_shard's beta is p ** round: round 1 with p = beta gives beta itself
    shard = dagger_shard(scene, episodes, bc, sim, agent_policy(agent), round_index=1, p=float(config.dagger_beta))
    for row in shard.episodes + shard.samples + shard.steps:
        row["episode_id"] = row["episode_id"].replace("_rnav_r1", tag)
    for row in shard.samples:
        row["sample_id"] = row["sample_id"].replace("_rnav_r1_", tag + "_")
    frames = {k.replace("_rnav_r1", tag): resize_frames(v, image_size) for k, v in shard.frames.items()}
    return {"samples": shard.samples, "episodes": [plain_row(r) for r in shard.episodes], "frames": frames,
            "rejected": {k: int(v) for k, v in shard.rejected.items()}}


def _dagger_task(sim: Any, payload: tuple[int, Any, int, str, int]) -> dict[str, Any]:
    """The worker side of `generate_dagger_cache` (module-level, so it pickles)."""
    house, config, image_size, checkpoint, round_index = payload
    return dagger_house_shard(house, config, image_size, sim, checkpoint, round_index)


def generate_dagger_cache(config: Any, image_size: int, root: Path, log: Any = None, checkpoint: str | None = None,
                          round_index: int = 1) -> Path:
    """Generate (or finish) one round's DAgger cache under `root` (module doc); returns `root`.

    `checkpoint` defaults to the first of ``data.dagger_checkpoint``.
    """
    from navmem.data.pipelines.house_cache import cache_houses, finished_record, house_path, read_house
    from navmem.scene.splits import houses_of_split, parse_house_range

    root = Path(root)
    checkpoint = checkpoint if checkpoint is not None else dagger_checkpoints(config)[0]
    record = dagger_record(config, image_size, checkpoint, round_index)
    if finished_record(root, record, "DAgger data of another checkpoint or config"):
        return root
    houses = houses_of_split(parse_house_range(config.dagger_houses), "train")
    if not houses:
        raise NavmemError(f"data.dagger_houses {config.dagger_houses!r} holds no train house")
    cache_houses(root, record, houses, _dagger_task, lambda h: (h, config, int(image_size), checkpoint, int(round_index)),
                 config, log, f"hiermem dagger round {round_index}")
    counts = {"episodes": 0, "samples": 0, "success": 0}
    for house in houses:
        shard = read_house(house_path(root, house))
        counts["episodes"] += len(shard["episodes"])
        counts["samples"] += len(shard["samples"])
        counts["success"] += sum(bool(json.loads(r["info_json"])["success"]) for r in shard["episodes"])
    atomic_write_json(root / "meta" / "info.json", {"generation": record, "houses": [int(h) for h in houses], "counts": counts})
    return root


def is_dagger_rollout(episode_id: str) -> bool:
    """Whether a cached rollout id is a DAgger one."""
    return bool(_TAG.search(str(episode_id)))


def repeat_for_share(items: list[list[int]], is_dagger: list[bool], share: float) -> list[list[int]]:
    """`items` with the DAgger ones repeated so they make about `share` of the result (never fewer than once)."""
    dagger = [it for it, d in zip(items, is_dagger) if d]
    base = [it for it, d in zip(items, is_dagger) if not d]
    if not dagger or not base or share <= 0:
        return list(items)
    copies = max(1, round(share / (1.0 - share) * len(base) / len(dagger)))
    return base + dagger * copies
