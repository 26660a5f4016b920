"""Behaviour-cloning rollouts of one house with perturbed ones beside them: the hiermem recipes' training data.

For one house the `bc` pipeline's shard function (`navmem.data.pipelines.bc.generate_shard`: VLMB
Stage 1-2 episodes, cross-validated, rolled out by the shortest-path follower; R-Nav and VLMB
instructions) renders at ``render_size``; then ``noisy_rollouts`` more rollouts of every episode in
which a random turn or step replaces the follower's action with probability ``noise``, and
``push_rollouts`` in which a forward-pushing mover does with probability ``push_noise`` (DAgger
rollouts with a scripted policy, `navmem.data.pipelines.bc.dagger_shard`): the follower labels every
visited state, so the data shows how to recover from the drift a learned policy makes. Frames are
resized to the policy's input size with the hiermem processor's own resize, so training sees what
evaluation feeds the model.

`config` here is the hiermem recipes' data section (`navmem.train.recipes.hiermem_data.HierMemDataConfig`):
its ``bc()`` gives the bc pipeline's config, its fields the rollouts' counts and noise.
"""

from __future__ import annotations

import dataclasses
import zlib
from typing import Any

import numpy as np

NON_STOP = (1, 2, 3)  # MOVE_FORWARD, TURN_LEFT, TURN_RIGHT: a random perturbation never stops


def random_mover(episode_id: str, seed: int) -> Any:
    """`make_policy` result: uniform random non-stop actions, seeded by the episode id."""
    rng = np.random.default_rng([int(seed), zlib.crc32(episode_id.encode())])

    def act(_obs: Any) -> int:
        return int(NON_STOP[int(rng.integers(len(NON_STOP)))])

    return act


def forward_pusher(episode_id: str, seed: int) -> Any:
    """`make_policy` result: MOVE_FORWARD 85% of the time, else a random turn (seeded by the episode id).

    Mixed into the follower's rollouts it drives the agent past its goal and into walls, the states
    a behaviour-cloned policy reaches and the follower's own rollouts never show (a trained policy
    pushed on against walls for hundreds of steps; docs/log.md, run 6).
    """
    rng = np.random.default_rng([int(seed), zlib.crc32(episode_id.encode()), 1])

    def act(_obs: Any) -> int:
        return 1 if rng.random() < 0.85 else int(rng.choice((2, 3)))

    return act


def perturbed_shard(scene: str, episodes: list[Any], bc: Any, sim: Any, mover: Any, noise: float,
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


def house_shard(house: int, config: Any, image_size: int, sim: Any) -> dict[str, Any]:
    """One house's rows and frames: the follower's rollouts and the noisy ones (module doc)."""
    from navmem.data.pipelines.bc import bc_episodes, generate_shard
    from navmem.data.loaders.imitation import ShardReader
    from navmem.scene.house import scene_id_for_seed

    scene = scene_id_for_seed(int(house))
    bc = config.bc()
    shards = [generate_shard(scene, bc, sim)]
    episodes = bc_episodes(ShardReader(shards), scene) if shards[0].episodes else []
    perturbed = [("n", r, config.noise, random_mover) for r in range(config.noisy_rollouts)]
    perturbed += [("p", r, config.push_noise, forward_pusher) for r in range(config.push_rollouts)]
    for tag, r, noise, mover in perturbed:
        if not episodes:
            break
        # DAgger's round r + 1 with p = 1 - noise draws beta = (1 - noise) ** (r + 1); one round at
        # beta = 1 - noise each is what we want, so every perturbed round is "round 1" of its own seed.
        offset = 1000 * (r + 1) + (500 if tag == "p" else 0)
        shards.append(perturbed_shard(scene, episodes, dataclasses.replace(bc, seed=bc.seed + offset), sim,
                                       mover, noise, f"_{tag}{r + 1}"))
    samples = [r for s in shards for r in s.samples]
    rows = [r for s in shards for r in s.episodes]
    frames = {k: resize_frames(np.asarray(v), image_size) for s in shards for k, v in s.frames.items()}
    return {"samples": samples, "episodes": [plain_row(r) for r in rows], "frames": frames,
            "rejected": {k: int(v) for s in shards for k, v in s.rejected.items()}}


def plain_row(row: dict[str, Any]) -> dict[str, Any]:
    """A shard row with numpy scalars as plain Python values (for JSON)."""
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
