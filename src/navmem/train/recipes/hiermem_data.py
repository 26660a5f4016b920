"""The hiermem recipes' data section: what is generated, and how it is served in episode chunks.

**Generation** (no ``--data``): `navmem.data.pipelines.house_cache.generate_cache` caches, per house
of ``data.houses``, the `bc` pipeline's follower rollouts and the perturbed rollouts beside them
(`navmem.data.pipelines.perturbed`) under ``RUN/data``; with ``data.dagger_checkpoint`` the DAgger
rounds (`navmem.data.pipelines.dagger`) under ``RUN/dagger``.

**Serving.** The training loop draws uniform random batches of dataset items. An item here is a
*chunk*: up to ``data.chunk`` samples of one rollout and instruction source, consecutive steps, so
they share their frames; a batch of ``train.batch_size`` chunks encodes each distinct frame once
(the policy's collator deduplicates by ``frame_ids``). So ``train.batch_size`` counts chunks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from navmem.errors import NavmemError
from navmem.train.chunks import SampleChunks, chunk_items

FORMAT = 2  # 2: samples carry the auxiliary target and semantic-grid labels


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
    # a frozen pretrained tower's features computed once per frame, under each reader's features/ (hiermem_features);
    # false keeps the tower in every step
    cache_features: bool = True
    seed: int = 0
    workers: int = 2  # generation processes (one simulator each); the data does not depend on it
    # the follower's STOP this close to the goal (m; 0: the goal's 3 m radius), deeper than the success radius
    stop_radius: float = 0.0
    # DAgger (navmem.data.pipelines.dagger): rollouts driven by this checkpoint, labelled by the follower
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
    # held-out chunks the stop threshold is calibrated on before it (`navmem calibrate stop`); 0 = argmax stops
    eval_calibrate_chunks: int = 200
    # the agent draws its moves from the policy (recorded with the threshold; the hiermem agent's `sample`)
    eval_sample: bool = True

    def __post_init__(self) -> None:
        from navmem.scene.splits import parse_house_range

        for name in ("houses", "eval_houses"):
            if len(parse_house_range(getattr(self, name))) == 0:
                raise NavmemError(f"data.{name} {getattr(self, name)!r} selects no house")
        for name in ("episodes_per_house", "chunk", "render_size", "eval_workers", "workers"):
            if int(getattr(self, name)) < 1:
                raise NavmemError(f"data.{name} must be >= 1, got {getattr(self, name)!r}")
        if min(self.noisy_rollouts, self.eval_per_house, self.max_history, self.eval_calibrate_chunks) < 0:
            raise NavmemError("data.noisy_rollouts, data.eval_per_house, data.max_history and "
                              "data.eval_calibrate_chunks must be >= 0")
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
                        min_target_pixels=self.min_target_pixels, stop_radius=self.stop_radius)

    def generation_record(self, image_size: int) -> dict[str, Any]:
        """The fields that decide the cached data (the serving and evaluation ones do not)."""
        keep = ("houses", "episodes_per_house", "render_size", "min_target_pixels", "instructions",
                "cross_validate", "noisy_rollouts", "noise", "push_rollouts", "push_noise", "seed")
        record = {"format": FORMAT, "image_size": int(image_size), **{k: getattr(self, k) for k in keep}}
        if self.stop_radius:  # recorded only when set, so the caches made before it still match
            record["stop_radius"] = self.stop_radius
        return record


# ----------------------------------------------------------------------------- serving
def episode_chunks(samples: Any, chunk: int) -> SampleChunks:
    """Chunks of up to `chunk` consecutive samples of one rollout and instruction source (module doc);
    `samples` an `ImitationDataset`."""
    groups: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for i, row in enumerate(samples.rows):
        source = row["sample_id"].rsplit("_", 2)[-2]  # "<episode>_<source>_<step>"
        groups.setdefault((row["episode_id"], source), []).append((int(row["memory"][-1]), i))
    return SampleChunks(samples, chunk_items(groups, chunk))
