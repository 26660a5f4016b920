"""The `bc` pipeline: behaviour-cloning data from the shortest-path follower, and DAgger rounds, as shards.

**Episodes.** Move-to episodes only, one goal each: Stage-1 R-Nav ("move to the X") and the
Stage-2 enriched, cross-validated VLMB sentence of the same episode (Move-to-Anything trains on both:
"each sample contains a R-Nav instruction and a VLMB instruction"). Composed multi-step episodes
are evaluation-only and refused (`check_trainable`).

**The pipeline** (`generate_shard(scene_id, config, sim)`): the vlmb pipeline
(`navmem.data.pipelines.vlmb.generate_shard`) samples, enriches and cross-validates the house's single-segment
episodes; each kept episode is then rolled out by the follower in the simulator (beta = 1), and
becomes one episode row, one step row and frame per step, and one sample per step and instruction
source ("rnav", "vlmb" or both, sharing the episode's frames). Sample rows keep the store's columns:
`memory_frames` = frames 0..t, `target_action` = the label; `extra_json` holds step, inflection,
executed action, beta, round and instruction source. `dagger_shard` makes a DAgger round's shard
from the same episodes (read back with `bc_episodes`) and a policy.

Rollouts, labels and inflection weighting are `navmem.data.pipelines.imitation`'s.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from navmem.data.chat import ChatSettings
from navmem.data.pipelines.moveto import FOLLOWER_STEP_CAP
from navmem.data.pipelines import vlmb
from navmem.data.pipelines.imitation import (
    PolicyAct,
    Rollout,
    check_trainable,
    dagger_beta,
    dagger_rollout,
    expert_rollout,
)
from navmem.data.pipelines.validate import FILTERS
from navmem.data.store.shard import EPISODE_COLUMNS, Shard
from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.scene.house import seed_from_scene_id
from navmem.scene.splits import split_of
from navmem.sim.base import SimConfig

PIPELINE = "bc"
INSTRUCTION_SOURCES = ("rnav", "vlmb")
INSTRUCTION_CHOICES = ("rnav", "vlmb", "both")
EXPERT_FAILED = "bc: expert did not stop inside the goal radius"


# ----------------------------------------------------------------------------- the bc pipeline
@dataclass(frozen=True)
class BcConfig:
    """Everything that decides a bc shard (saved with the dataset; two levels deep at most)."""

    seed: int = 0
    episodes_per_house: int = field(default=8, metadata={"help": "Stage-1 episodes sampled per house (before filtering)"})
    frame_size: int = field(default=128, metadata={"help": "frame width and height in pixels"})
    instructions: str = field(default="both", metadata={"help": "instruction per sample: rnav, vlmb or both (two samples per step)"})
    enricher: str = field(default="ground_truth", metadata={"help": "Stage-2 enricher: ground_truth or chat"})
    chat: ChatSettings = field(default_factory=ChatSettings)
    cross_validate: bool = field(default=True, metadata={"help": "apply VLMB's cross-validation filters (off: the ablation)"})
    min_target_pixels: int = field(default=20, metadata={"help": "fewest target pixels in the first frame"})
    attempts_per_episode: int = field(default=40, metadata={"help": "Stage-1 start poses tried per requested episode"})
    step_cap: int = field(default=FOLLOWER_STEP_CAP, metadata={"help": "expert rollout step cap per episode"})
    stop_radius: float = field(default=0.0, metadata={
        "help": "the follower's STOP within this many metres of the goal, if less than its radius (0: the radius)"})

    def __post_init__(self) -> None:
        if self.instructions not in INSTRUCTION_CHOICES:
            raise NavmemError(f"bc config: instructions {self.instructions!r}; choose one of: "
                              f"{', '.join(INSTRUCTION_CHOICES)}")
        for name in ("episodes_per_house", "step_cap", "attempts_per_episode"):
            if int(getattr(self, name)) < 1:
                raise NavmemError(f"bc config: {name} must be >= 1, got {getattr(self, name)!r}")
        if not (math.isfinite(self.stop_radius) and self.stop_radius >= 0):
            raise NavmemError(f"bc config: stop_radius must be a finite number of metres >= 0, got {self.stop_radius!r}")
        self.vlmb_config()  # the enricher, frame size and thresholds are checked there

    @property
    def sources(self) -> tuple[str, ...]:
        """The instruction sources each step becomes a sample for."""
        return INSTRUCTION_SOURCES if self.instructions == "both" else (self.instructions,)

    def vlmb_config(self) -> vlmb.VlmbConfig:
        """Stages 1-2 and cross-validation: single segments only (compositions never train)."""
        return vlmb.VlmbConfig(
            seed=self.seed, episodes_per_house=self.episodes_per_house, segments=1, frame_size=self.frame_size,
            enricher=self.enricher, chat=self.chat, filters=FILTERS if self.cross_validate else (),
            min_target_pixels=self.min_target_pixels, attempts_per_episode=self.attempts_per_episode,
            step_cap=self.step_cap,
        )

    def sim_config(self) -> SimConfig:
        """The simulator settings this config needs."""
        return SimConfig(width=self.frame_size, height=self.frame_size)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> BcConfig:
        """Rebuild from `dataclasses.asdict` output; NavmemError on unknown keys."""
        unknown = sorted(set(d) - {f.name for f in fields(BcConfig)})
        if unknown:
            raise NavmemError(f"bc config: unknown field(s) {unknown}")
        kw = dict(d)
        if isinstance(kw.get("chat"), dict):
            bad = sorted(set(kw["chat"]) - {f.name for f in fields(ChatSettings)})
            if bad:
                raise NavmemError(f"bc config: unknown chat field(s) {bad}")
            kw["chat"] = ChatSettings(**kw["chat"])
        return BcConfig(**kw)


@dataclass(frozen=True)
class BcEpisode:
    """A trainable episode and its instruction per source ("rnav", "vlmb")."""

    episode: Episode
    instructions: dict[str, str]

    def with_source(self, source: str) -> Episode:
        """The episode carrying the instruction of `source`."""
        if source not in self.instructions:
            raise NavmemError(f"episode {self.episode.episode_id}: no {source!r} instruction "
                              f"(has {sorted(self.instructions)})")
        return dataclasses.replace(self.episode, instruction=self.instructions[source])


def stop_within(episode: Episode, radius: float) -> Episode:
    """`episode` with every goal's radius at most `radius` (0: as they are), for the follower that labels it:
    its STOP comes that close, so a policy that learns it stops inside the success radius, not on its edge
    (the start lies just outside that radius, and 3.1 m looks much like 2.9 m)."""
    if not radius:
        return episode
    goals = tuple(dataclasses.replace(g, radius=min(g.radius, float(radius))) for g in episode.goals)
    return dataclasses.replace(episode, goals=type(episode.goals)(goals))


def generate_shard(scene_id: str, config: BcConfig, sim: Any) -> Shard:
    """One house's behaviour-cloning data (module doc): vlmb's kept episodes, rolled out by the follower."""
    if not isinstance(config, BcConfig):
        raise NavmemError(f"bc pipeline takes a BcConfig, got {type(config).__name__}")
    source_shard = vlmb.generate_shard(scene_id, config.vlmb_config(), sim)
    shard = Shard(scene_id=scene_id)
    shard.rejected.update(source_shard.rejected)
    for row in source_shard.episodes:
        item = bc_episode_of_vlmb_row(row)
        rollout = expert_rollout(sim, stop_within(item.episode, config.stop_radius), config.step_cap)
        if not rollout.success:
            shard.rejected[EXPERT_FAILED] += 1
            continue
        add_rollout(shard, rollout, item, config.sources, round_index=0, split=str(row["split"]))
    return shard


def dagger_shard(
    scene_id: str,
    episodes: Sequence[BcEpisode],
    config: BcConfig,
    sim: Any,
    make_policy: Callable[[Episode], PolicyAct],
    round_index: int,
    p: float,
) -> Shard:
    """DAgger round `round_index` over one house's episodes: beta = p ** round, labels by the follower.

    `make_policy(episode)` returns the policy's act function for one episode (e.g. an agent reset
    with `GoalSpec.from_episode(episode)`, returning its `act`); it sees the instruction of the
    source being rolled out. Each (episode, source) is one rollout, with its own id
    "<episode>_<source>_r<round>" and its own frames; rollout k draws from
    default_rng([seed, house, round, k]), so a round depends only on its arguments.
    """
    beta = dagger_beta(p, round_index)
    shard = Shard(scene_id=scene_id)
    house = seed_from_scene_id(scene_id)
    k = 0
    for item in episodes:
        if item.episode.scene_id != scene_id:
            raise NavmemError(f"episode {item.episode.episode_id} is in {item.episode.scene_id}, not {scene_id}")
        for source in config.sources:
            episode = stop_within(item.with_source(source), config.stop_radius)
            rng = np.random.default_rng([int(config.seed), house, int(round_index), k])
            k += 1
            policy = make_policy(episode) if beta < 1.0 else None
            rollout = dagger_rollout(sim, episode, policy, beta, rng, config.step_cap)
            rollout.episode_id = f"{episode.episode_id}_{source}_r{int(round_index)}"
            add_rollout(shard, rollout, item, (source,), round_index=int(round_index),
                        split=str(item.episode.info.get("split", split_of(house))))
    return shard


def bc_episodes(reader: Any, scene_id: str | None = None) -> list[BcEpisode]:
    """The trainable episodes recorded in a bc dataset's episode rows (round 0), optionally of one scene."""
    from navmem.data.loaders.samples import table_columns

    cols = table_columns(reader.episodes, ("episode_id", "scene_id", "pipeline", "info_json"), "episodes")
    out = []
    for eid, sid, pipeline, info_json in zip(cols["episode_id"], cols["scene_id"], cols["pipeline"], cols["info_json"]):
        if pipeline != PIPELINE or (scene_id is not None and sid != scene_id):
            continue
        try:
            info = json.loads(info_json)
            record, instructions, round_index = info["episode"], dict(info["instructions"]), int(info["round"])
        except (KeyError, TypeError, ValueError) as exc:
            raise NavmemError(f"bc episode row {eid!r}: info_json lacks the episode record ({exc})") from None
        if round_index == 0:
            out.append(BcEpisode(Episode.from_dict(record, source=f"bc episode {eid}"), instructions))
    return out


def add_rollout(shard: Shard, rollout: Rollout, item: BcEpisode, sources: Sequence[str], round_index: int,
                split: str) -> None:
    """Append one rollout as an episode row, step rows, frames and a sample per step and source."""
    eid = rollout.episode_id
    n = len(rollout.labels)
    flags = rollout.inflections
    info = {
        "episode": item.episode.to_dict(),
        "instructions": dict(item.instructions),
        "sources": list(sources),
        "round": int(round_index),
        "beta": rollout.beta,
        "success": rollout.success,
        "stopped": rollout.stopped,
        "final_distance": rollout.final_distance if math.isfinite(rollout.final_distance) else None,
        "expert_steps": int(sum(1 for a, b in zip(rollout.labels, rollout.executed) if a == b)),
    }
    row = {"episode_id": eid, "scene_id": item.episode.scene_id, "split": split, "pipeline": PIPELINE,
           "instruction": item.instructions[sources[0]], "num_steps": n, "info_json": json.dumps(info, sort_keys=True)}
    shard.episodes.append({c: row[c] for c in EPISODE_COLUMNS})
    for t, (state, executed) in enumerate(zip(rollout.states, rollout.executed)):
        x, y, z = (float(v) for v in state.position)
        shard.steps.append({"episode_id": eid, "step_index": t, "x": x, "y": y, "z": z,
                            "heading": float(state.heading), "action": int(executed), "frame_index": t})
    goal = item.episode.goals[0]
    for source in sources:
        for t in range(n):
            extra = {"step": t, "inflection": bool(flags[t]), "executed_action": int(rollout.executed[t]),
                     "beta": rollout.beta, "round": int(round_index), "instruction_source": source,
                     "eval_only": False}
            if len(rollout.target_fraction) == n:
                extra["target_fraction"] = round(float(rollout.target_fraction[t]), 6)
                extra["target_x"] = None if rollout.target_x[t] is None else round(float(rollout.target_x[t]), 4)
            if len(rollout.category_grids) == n:
                extra["category_grid"] = rollout.category_grids[t].tobytes().hex()
            shard.samples.append({
                "sample_id": f"{eid}_{source}_{t:04d}", "episode_id": eid, "pipeline": PIPELINE,
                "instruction": item.instructions[source], "goal_kind": "moveto",
                "goal_category": str(goal.category or ""), "answer": "", "answer_kind": "action",
                "answer_x": None, "answer_y": None, "memory_frames": list(range(t + 1)),
                "target_action": int(rollout.labels[t]), "goal_image_frame": -1,
                "extra_json": json.dumps(extra, sort_keys=True),
            })
    shard.frames[eid] = np.stack(rollout.frames).astype(np.uint8) if n else np.zeros((0, 1, 1, 3), np.uint8)


# ----------------------------------------------------------------------------- glue to the vlmb pipeline
def bc_episode_of_vlmb_row(row: dict[str, Any]) -> BcEpisode:
    """The bc episode of one vlmb episode row: its R-Nav and VLMB instructions (NavmemError if not trainable)."""
    episode = vlmb.episode_from_row(row)
    info = json.loads(row["info_json"])
    check_trainable(episode)
    return BcEpisode(episode, {"rnav": str(info["base_instruction"]), "vlmb": episode.instruction})


def shard_counts(shard: Shard) -> dict[str, Any]:
    """Episodes, samples and rejections of a bc shard, for printing."""
    return {"episodes": len(shard.episodes), "samples": len(shard.samples),
            "rejected": dict(sorted(Counter(shard.rejected).items()))}
