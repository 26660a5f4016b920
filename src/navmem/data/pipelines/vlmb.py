"""The vlmb pipeline: VLMB Stages 1-3 for one house, as a `Shard` of episodes, steps, frames and samples.

`generate_shard(scene_id, config, sim)` (any `Simulator`):

1. **Stage 1** — `data.moveto.sample_house` samples `episodes_per_house` chains of `segments`
   move-to segments (its own generator is `default_rng([config.seed, scene_seed(scene_id)])`, the contract's);
   its failed attempts are counted in `Shard.rejected` as "stage1: <reason>".
2. **Replay** — each segment is followed again with the shortest-path follower from where the last
   one stopped, rendering every step: the pose, the follower's action and the frame of every step
   are the discrete-action training data. The replay must retrace the episode's reference path
   (to 1e-6 m; "replay: path differs" otherwise), so the recorded steps are the episode's.
3. **Stage 2** — every segment's first frame goes to the enricher ("ground_truth" or "chat"); a
   refusal is counted as "enrich: <reason>".
4. **Cross-validation** — `data.validate.Validator` (the configured filters, plus the chat-model
   filter when `chat_filter` is set): "validate: <reason>". An episode is kept only when all its
   segments pass. Enrichment choices draw from `default_rng([config.seed, scene_seed(scene_id), index + 1])`
   for the index-th sampled episode, so one episode's sentence does not depend on the others'.
5. **Stage 3** — chains of more than one segment are composed ("move to the couch, then move to
   the tan couch") and marked evaluation-only unless `eval_only_multistep` is False.
6. **Rows** — one episode row (its `info_json` holds the full `Episode` record under "episode",
   "eval_only", the base instructions and every enrichment with its claims), one step row and one
   frame per step (frame_index = step_index; a segment's STOP is a step, so the junction pose of a
   chain appears twice: STOP of one segment, first step of the next), and one "action" sample per
   step: memory_frames = the frames so far (the current one last), target_action = the follower's
   action, the episode's instruction, and in `extra_json` the segment, its sentence and eval_only.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from navmem.data.chat import ChatClient, ChatSettings
from navmem.data.pipelines.moveto import FOLLOWER_STEP_CAP, MoveToConfig, sample_house
from navmem.data.pipelines.compose import compose_episode
from navmem.data.pipelines.enrich import ChatEnricher, Enricher, Enrichment, GroundTruthEnricher, Rejection, View
from navmem.data.pipelines.validate import FILTERS, ValidationConfig, ValidationSummary, Validator
from navmem.data.store.shard import Shard
from navmem.episode import Episode
from navmem.errors import NavmemError
from navmem.scene.house import scene_seed
from navmem.scene.splits import split_of
from navmem.sim.base import Action, AgentState, SceneGraph, SimConfig, Simulator, quaternion_to_heading
from navmem.sim.follower import ShortestPathFollower

PIPELINE = "vlmb"
ENRICHERS = ("ground_truth", "chat")
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VlmbConfig:
    """Everything that decides a vlmb shard (saved with the dataset; two levels deep at most)."""

    seed: int = 0
    episodes_per_house: int = field(default=8, metadata={"help": "Stage-1 episodes sampled per house (before filtering)"})
    segments: int = field(default=1, metadata={"help": "move-to segments per episode; > 1 composes (evaluation-only)"})
    frame_size: int = field(default=128, metadata={"help": "frame width and height in pixels"})
    enricher: str = field(default="ground_truth", metadata={"help": "Stage-2 enricher: ground_truth or chat"})
    chat: ChatSettings = field(default_factory=ChatSettings)
    filters: tuple[str, ...] = field(default=FILTERS, metadata={"help": f"cross-validation filters ({', '.join(FILTERS)})"})
    chat_filter: bool = field(default=False, metadata={"help": "also ask the chat model to confirm each kept segment"})
    min_target_pixels: int = field(default=20, metadata={"help": "fewest target pixels in the first frame"})
    min_target_fraction: float = field(default=0.002, metadata={"help": "fewest target pixels, as a share of the frame"})
    min_visible_fraction: float = field(default=0.4, metadata={"help": "least visible share of the target's silhouette"})
    eval_only_multistep: bool = field(default=True, metadata={"help": "mark composed (multi-segment) episodes evaluation-only"})
    attempts_per_episode: int = field(default=40, metadata={"help": "Stage-1 start poses tried per requested episode"})
    step_cap: int = field(default=FOLLOWER_STEP_CAP, metadata={"help": "follower step cap per segment"})

    def __post_init__(self) -> None:
        if self.enricher not in ENRICHERS:
            raise NavmemError(f"unknown enricher {self.enricher!r}; choose one of: {', '.join(ENRICHERS)}")
        if self.episodes_per_house < 1 or self.segments < 1 or self.frame_size < 8:
            raise NavmemError(
                f"vlmb config: episodes_per_house ({self.episodes_per_house}) and segments ({self.segments}) "
                f"must be >= 1 and frame_size ({self.frame_size}) >= 8"
            )
        ValidationConfig(filters=tuple(self.filters))  # raises on unknown filter names
        # Settings under which no episode can ever be kept: refuse them before any work starts.
        if self.step_cap < 1:
            raise NavmemError(f"vlmb config: step_cap must be >= 1 (the follower needs a step), got {self.step_cap}")
        if self.attempts_per_episode < 1:
            raise NavmemError(f"vlmb config: attempts_per_episode must be >= 1, got {self.attempts_per_episode}")
        if self.min_target_pixels > self.frame_size * self.frame_size:
            raise NavmemError(f"vlmb config: min_target_pixels {self.min_target_pixels} exceeds the "
                              f"{self.frame_size}x{self.frame_size} frame")
        if not (0.0 <= self.min_target_fraction <= 1.0 and 0.0 <= self.min_visible_fraction <= 1.0):
            raise NavmemError(f"vlmb config: min_target_fraction ({self.min_target_fraction}) and "
                              f"min_visible_fraction ({self.min_visible_fraction}) must lie in [0, 1]")
        self.moveto_config()  # the Stage-1 settings must hold too

    def sim_config(self) -> SimConfig:
        """The simulator settings this config needs (a simulator factory is built from them)."""
        return SimConfig(width=self.frame_size, height=self.frame_size)

    def moveto_config(self) -> MoveToConfig:
        """Stage 1's settings."""
        return MoveToConfig(size=self.frame_size, attempts_per_episode=self.attempts_per_episode, step_cap=self.step_cap)

    def validation_config(self) -> ValidationConfig:
        """The cross-validation settings."""
        return ValidationConfig(
            filters=tuple(self.filters), min_target_pixels=self.min_target_pixels,
            min_target_fraction=self.min_target_fraction, min_visible_fraction=self.min_visible_fraction,
        )

    @staticmethod
    def from_dict(d: dict[str, Any]) -> VlmbConfig:
        """Rebuild from `dataclasses.asdict` output (e.g. a dataset's saved config); NavmemError on unknown keys."""
        known = {f.name for f in fields(VlmbConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise NavmemError(f"vlmb config: unknown field(s) {unknown}")
        kw = dict(d)
        if isinstance(kw.get("chat"), dict):
            chat_known = {f.name for f in fields(ChatSettings)}
            bad = sorted(set(kw["chat"]) - chat_known)
            if bad:
                raise NavmemError(f"vlmb config: unknown chat field(s) {bad}")
            kw["chat"] = ChatSettings(**kw["chat"])
        if "filters" in kw:
            kw["filters"] = tuple(kw["filters"])
        return VlmbConfig(**kw)


@dataclass
class _Segment:
    states: list[AgentState]  # one per step (the STOP step last)
    actions: list[Action]
    frames: list[np.ndarray]
    semantic: np.ndarray  # of the first frame


def replay(sim: Simulator, episode: Episode, step_cap: int) -> list[_Segment] | str:
    """Follow every segment again, rendering each step; a reason string if it does not retrace the path."""
    state = AgentState(episode.start_position, quaternion_to_heading(episode.start_rotation))
    segments: list[_Segment] = []
    path: list[Vec3] = []
    follower = ShortestPathFollower(sim)
    for goal in episode.goals:
        actions, states = follower.rollout(state, goal.position, goal.radius, step_cap)
        if not actions or actions[-1] != Action.STOP:
            return "replay: follower did not stop"
        for s in states:
            p = tuple(float(v) for v in s.position)
            if not path or p != path[-1]:
                path.append(p)  # type: ignore[arg-type]
        frames, semantic = [], None
        for s in states[: len(actions)]:
            obs = sim.set_state(s)
            frames.append(obs.rgb.copy())
            if semantic is None:
                semantic = obs.semantic.copy()
        segments.append(_Segment(states[: len(actions)], actions, frames, semantic))  # type: ignore[arg-type]
        state = states[-1]
    # The episode stores its start heading as a quaternion, which reads back within an ulp of the
    # sampler's heading; the replay (like any evaluation) starts from the stored record, so allow
    # float noise, while a different action anywhere would move the path by centimetres.
    ref = np.asarray(episode.reference_path, dtype=np.float64)
    if len(path) != len(ref) or (len(ref) and float(np.abs(np.asarray(path) - ref).max()) > 1e-6):
        return "replay: path differs"
    return segments


def build_enricher(config: VlmbConfig) -> Enricher:
    """The configured Stage-2 enricher."""
    return ChatEnricher(config.chat) if config.enricher == "chat" else GroundTruthEnricher()


def _enrichment_record(e: Enrichment) -> dict[str, Any]:
    return {"sentence": e.sentence, "style": e.style, "source": e.source, "claims": [asdict(c) for c in e.claims]}


def generate_shard(scene_id: str, config: VlmbConfig, sim: Simulator, enricher: Enricher | None = None,
                   validator_chat: ChatClient | None = None) -> Shard:
    """One house's vlmb data (module docstring). `enricher` / `validator_chat` override the config's (tests)."""
    if (sim.config.width, sim.config.height) != (config.frame_size, config.frame_size):
        raise NavmemError(
            f"vlmb: the simulator renders {sim.config.width}x{sim.config.height} but frame_size is "
            f"{config.frame_size}; build it with config.sim_config()"
        )
    key = scene_seed(scene_id)
    shard = Shard(scene_id)
    episodes, _, report = sample_house(sim, scene_id, config.episodes_per_house, config.segments,
                                       config.seed, config.moveto_config())
    for reason, n in sorted(report.rejected.items()):
        shard.rejected[f"stage1: {reason}"] += n
    own_enricher = enricher is None
    enricher = enricher if enricher is not None else build_enricher(config)
    own_chat = validator_chat is None and config.chat_filter
    chat = validator_chat if validator_chat is not None else (ChatClient(config.chat) if config.chat_filter else None)
    validator = Validator(config.validation_config(), sim.config, chat)
    graph = sim.scene_graph()
    try:
        for index, episode in enumerate(episodes):
            rng = np.random.default_rng([int(config.seed), key, index + 1])
            reason, kept = _one_episode(sim, graph, episode, config, enricher, validator, rng)
            if reason is not None:
                shard.rejected[reason] += 1
            else:
                _add_rows(shard, *kept)
    finally:
        if own_enricher and isinstance(enricher, ChatEnricher):
            enricher.close()
        if own_chat and chat is not None:
            chat.close()
    return shard


def _one_episode(sim: Simulator, graph: SceneGraph, episode: Episode, config: VlmbConfig, enricher: Enricher,
                 validator: Validator, rng: np.random.Generator) -> tuple[str | None, tuple]:
    segments = replay(sim, episode, config.step_cap)
    if isinstance(segments, str):
        return segments, ()
    enrichments: list[Enrichment] = []
    for k, (goal, seg) in enumerate(zip(episode.goals, segments)):
        view = View(episode.episode_id, k, goal.instruction, int(goal.object_id), graph,  # type: ignore[arg-type]
                    seg.states[0], seg.frames[0], seg.semantic)
        result = enricher.enrich(view, rng)
        if isinstance(result, Rejection):
            return f"enrich: {result.reason}", ()
        reason = validator.check(view, result)
        if reason is not None:
            return f"validate: {reason}", ()
        enrichments.append(result)
    composed = compose_episode(episode, [e.sentence for e in enrichments], eval_only=config.eval_only_multistep)
    return None, (episode, composed, enrichments, segments)


def _add_rows(shard: Shard, episode: Episode, composed: Episode,
              enrichments: list[Enrichment], segments: list[_Segment]) -> None:
    eid = composed.episode_id
    eval_only = bool(composed.info.get("eval_only", False))
    starts = np.cumsum([0] + [len(s.actions) for s in segments]).tolist()
    info = {
        "eval_only": eval_only,
        "stage": composed.info.get("stage", 2),
        "segments": len(segments),
        "base_instruction": episode.instruction,
        "enrichments": [_enrichment_record(e) for e in enrichments],
        "segment_start_steps": starts[:-1],
        "episode": composed.to_dict(),
    }
    num_steps = int(starts[-1])
    shard.episodes.append({
        "episode_id": eid, "scene_id": composed.scene_id, "split": split_of(composed.scene_id),
        "pipeline": PIPELINE, "instruction": composed.instruction, "num_steps": num_steps,
        "info_json": json.dumps(info, sort_keys=True),
    })
    step = 0
    for k, (seg, goal) in enumerate(zip(segments, composed.goals)):
        extra = json.dumps({"segment": k, "subgoal_instruction": goal.instruction, "eval_only": eval_only}, sort_keys=True)
        for state, action in zip(seg.states, seg.actions):
            x, y, z = (float(v) for v in state.position)
            shard.steps.append({"episode_id": eid, "step_index": step, "x": x, "y": y, "z": z,
                                "heading": float(state.heading), "action": int(action), "frame_index": step})
            shard.samples.append({
                "sample_id": f"{eid}_{step:04d}", "episode_id": eid, "pipeline": PIPELINE,
                "instruction": composed.instruction, "goal_kind": "moveto", "goal_category": str(goal.category or ""),
                "answer": "", "answer_kind": "action", "answer_x": None, "answer_y": None,
                "memory_frames": list(range(step + 1)), "target_action": int(action), "goal_image_frame": -1,
                "extra_json": extra,
            })
            step += 1
    shard.frames[eid] = np.stack([f for seg in segments for f in seg.frames]).astype(np.uint8)


def shard_summary(shard: Shard) -> ValidationSummary:
    """Kept episodes and rejections per reason of a vlmb shard (Stage-1 attempts included), for printing."""
    return ValidationSummary(kept=len(shard.episodes), rejected=Counter(shard.rejected))


def episode_from_row(row: dict[str, Any]) -> Episode:
    """The enriched `Episode` record of a vlmb episode row (for evaluation on kept episodes)."""
    try:
        return Episode.from_dict(json.loads(row["info_json"])["episode"], source=f"vlmb episode {row.get('episode_id')}")
    except (KeyError, TypeError, ValueError) as exc:
        raise NavmemError(f"vlmb episode row {row.get('episode_id')!r}: no episode record in info_json ({exc})") from None
