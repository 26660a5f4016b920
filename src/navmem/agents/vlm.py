"""The compressed-memory agent: a `QwenNavigator` over a streaming KV-cache memory, plus a local planner.

Every step the agent appends its (pose, frame) to the memory (`navmem.policies.astra.memory`), so the
model's context holds the whole history at ~30 tokens a frame. At a *decision point* — the first
step, every `decide_every` steps, when the last sub-goal was reached, or when the plan to it
failed — it asks the model (greedy) for the next frontier or target, parses the
`<coordinate>x, y</coordinate>` (map convention of `navmem.policies.coordinates`: x = world x, y = world z)
and walks there with a local planner (`answer_mode="choice"` reads a frontier answer as the listed
candidate frontier the model scores likeliest, `StreamingMemory.score`; the kind, frontier or
target, and a target's coordinate stay the model's own greedy answer):

- with a simulator (any `Simulator`): the shortest-path follower (`sim/follower.py`) towards the
  snapped point;
- without one (or with planner="map"): fast marching over the agent's own occupancy map
  (`navmem.sim.occupancy`), from depth and pose only; a point beyond the mapped area is approached
  through the map's frontier nearest to it until a path to it exists (`navmem.agents.vlm_planner`).

It stops when the latest answer names the target and the agent is inside the goal's radius of that
point (the radius is part of the task; the goal's position is never read). An answer that does not
parse falls back to exploration — the nearest frontier of the agent's own map — until the next
decision is due (`decide_every` steps later), and is counted in `stats["parse_failures"]`; so is a
point with no navigable place near it (`stats["unreachable"]`).

Multi-step (lifelong) episodes keep the memory across sub-goals: a new sub-goal replaces the
instruction in the prompt prefix (one cache rebuild, `StreamingMemory.set_prefix`) and forces a
decision; `clear_memory_per_subgoal` empties it instead (AstraNav-Memory's memory ablation). An image
goal's picture (`obs.info["goal_image"]`) joins the memory when its sub-goal begins. Training's
decision settings apply at inference too: `bank_every` (frames kept every k steps, plus each
decision's current one), `max_frontiers` (the candidate frontiers of the agent's own map listed
in the question) and `current_views` (before each decision the agent turns in place and keeps that
many views all around, as the released code keeps four 90 degrees apart: 18 turns of 15 degrees a
decision, so raise `decide_every` with it); with a checkpoint of `navmem train` they default to what
it was trained with.

`build_vlm_agent(sim, seed, checkpoint, options)` is the builder the agent factory calls: a saved
navigator (any form `navmem.policies.loading.load_policy` takes), or without one the tiny random navigator;
`options` are strings parsed into `VLMAgentConfig` fields (see `VLM_OPTIONS`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from navmem.agents.base import GoalSpec
from navmem.agents.vlm_config import VLM_OPTIONS, AnswerMode, Planner, VLMAgentConfig, parse_vlm_options
from navmem.agents.vlm_planner import LocalPlanner
from navmem.errors import NavmemError
from navmem.sim.base import Action, AgentState, Observation, SimConfig, Simulator
from navmem.sim.occupancy import OccupancyMap

Vec3 = tuple[float, float, float]
# the settings live in `navmem.agents.vlm_config`; these names stay importable from here
__all__ = ["VLM_OPTIONS", "AnswerMode", "Planner", "VLMAgent", "VLMAgentConfig", "build_vlm_agent", "parse_vlm_options"]


@dataclass
class _Target:
    """What the agent is walking to: a world point and whether the model called it the target."""

    point: Vec3
    is_target: bool


class VLMAgent:
    """Streaming-memory navigator + local planner behind the Agent protocol (see module doc)."""

    def __init__(
        self,
        navigator: Any,
        tokenizer: Any,
        sim: Simulator | None = None,
        config: VLMAgentConfig = VLMAgentConfig(),
        seed: int = 0,
        camera: SimConfig | None = None,
    ) -> None:
        """`navigator` is a QwenNavigator, `tokenizer` its tokenizer; `sim` gives intrinsics and the follower.

        Without a simulator `camera` gives the intrinsics and body (a served agent: the robot's camera;
        default `SimConfig()`). Decoding is greedy, so `seed` changes nothing today; it is kept for the
        factory's signature.
        """
        from navmem.policies.astra.memory import StreamingMemory

        self.navigator = navigator.eval()
        self.tokenizer = tokenizer
        self.sim = sim
        self.camera = camera if camera is not None else SimConfig()
        self.config = config
        self.seed = int(seed)
        end_id = tokenizer.convert_tokens_to_ids("<|im_end|>")
        self.memory = StreamingMemory(
            navigator, max_frames=config.max_frames, evict_chunk=config.evict_chunk, stop_token_ids=(int(end_id),)
        )
        self.episode: GoalSpec | None = None
        # cumulative over episodes, as the baselines' stats are
        self.stats: dict[str, int] = {
            "steps": 0, "decisions": 0, "parsed": 0, "parse_failures": 0, "unreachable": 0, "targets_named": 0,
            "explore_steps": 0, "plan_steps": 0, "chosen": 0, "toward_unknown": 0, "look_steps": 0,
            "targets_doubted": 0,
        }  # fmt: skip
        self.planner = LocalPlanner(sim, config, self.stats)
        self.last_answer = ""
        self._kind_prefixes: list[list[int]] | None = None  # `kind_prefix_ids`, tokenised at the first use
        self._reset_state()

    def _reset_state(self) -> None:
        self._subgoal = -1
        self._instruction = ""
        self._target: _Target | None = None
        self._since_decision = 0
        self._force_decision = True
        self._no_answer = False  # the last decision gave no usable point: explore until the next one is due
        self._tpf: int | None = None
        self._steps = 0  # steps of this episode
        self._banked_step = -1  # the last step whose frame went into the memory
        self._look: list[float] | None = None  # while turning in place for the views: the offsets still to keep
        self._look_turned = 0.0  # degrees turned in this look so far

    # ---- protocol ------------------------------------------------------------------------------
    def reset(self, episode: GoalSpec) -> None:
        """New episode: empty memory (the prompt prefix only) and an empty map centred on the start."""
        self.episode = episode
        self._reset_state()
        sim_config = self._sim_config()
        self.planner.map = OccupancyMap(episode.start_position, sim_config, self.config.map)
        self._instruction = episode.goals[0].instruction or episode.instruction
        self.memory.reset(self._prefix_ids())

    def act(self, obs: Observation) -> Action:
        """Remember the view, decide when due, then follow the plan, explore, or STOP."""
        episode = self._require_episode()
        index = obs.subgoal
        if not 0 <= index < len(episode.goals):
            raise NavmemError(f"episode {episode.episode_id}: sub-goal {index} out of range ({len(episode.goals)} goals)")
        if index != self._subgoal:
            self._new_subgoal(index, obs.instruction or episode.goals[index].instruction or episode.instruction)
            image = obs.info.get("goal_image")
            if image is not None:  # an image goal: its picture joins the memory, as training puts it first
                self._remember_image(image)
        self.stats["steps"] += 1
        self._steps += 1
        assert self.map is not None
        self.map.integrate(obs.depth, obs.state)
        if obs.collided:
            reach = self._sim_config().agent_radius + self.config.map.cell
            self.map.mark_occupied(obs.state.position[0] - reach * math.sin(obs.state.heading),
                                   obs.state.position[2] - reach * math.cos(obs.state.heading))  # fmt: skip
        self._since_decision += 1
        due = (self._force_decision or self._since_decision >= self.config.decide_every
               or (self._target is None and not self._no_answer))
        if self._look is not None or (due and self.config.current_views):
            turn = self._look_around(obs)
            if turn is not None:
                self.stats["look_steps"] += 1
                return turn
        else:
            if due or self._steps % self.config.bank_every == 0:
                self._remember(obs)
            if due:
                self._decide(obs)
        radius = episode.goals[index].radius - self.config.stop_margin
        for attempt in range(2):
            if self._target is None:
                break
            if self._target.is_target and self._distance_to(obs.state, self._target.point) <= radius:
                return Action.STOP
            action = self._plan(obs.state, self._target.point)
            if action is not None:
                self.stats["plan_steps"] += 1
                return action
            # reached (or stuck at) this point: ask again now; explore if the new answer is no better
            self._target = None
            if attempt == 0:
                if self._banked_step != self._steps:
                    self._remember(obs)  # a decision always sees the current frame
                self._decide(obs)
        self.stats["explore_steps"] += 1
        return self.planner.explore(obs.state)

    # ---- memory and decisions ------------------------------------------------------------------
    def _prefix_ids(self) -> Any:
        import torch

        from navmem.policies.astra.prompt import prompt_prefix_ids

        instruction = self._instruction if self.config.instruction_in_prefix else None
        return torch.tensor([prompt_prefix_ids(self.tokenizer, instruction)])

    def _new_subgoal(self, index: int, instruction: str) -> None:
        first = self._subgoal < 0
        self._subgoal = index
        self._target = None
        self._force_decision = True
        if self.config.clear_memory_per_subgoal and not first:
            # the ablation: no frame of an earlier sub-goal stays in the model's context (the local
            # planner's occupancy map is not the model's memory and is kept)
            self._instruction = instruction
            self.memory.reset(self._prefix_ids())
            return
        if instruction != self._instruction:
            self._instruction = instruction
            if self.config.instruction_in_prefix and not first:
                self.memory.set_prefix(self._prefix_ids())
            elif self.config.instruction_in_prefix:
                self.memory.reset(self._prefix_ids())

    def _look_around(self, obs: Observation) -> Action | None:
        """One step of the turn in place before a decision (`current_views`); None once the decision is made.

        The current frame is view 0; turning left, the frame at each further 360/n degrees joins the
        memory (the loader's layout: the views follow the current frame, each with its heading); after
        the last one the decision is taken. The map integrates every frame on the way.
        """
        n = self.config.current_views
        if self._look is None:
            self._remember(obs)
            self._look, self._look_turned = [360.0 * k / n for k in range(1, n)], 0.0
        elif self._look_turned + 1e-6 >= self._look[0]:
            self._remember(obs)
            self._look.pop(0)
        if not self._look:
            self._look = None
            self._decide(obs)
            return None
        self._look_turned += self._sim_config().turn_deg
        return Action.TURN_LEFT

    def _remember(self, obs: Observation) -> None:
        self._append(obs.rgb, obs.state)
        self._banked_step = self._steps

    def _remember_image(self, image: np.ndarray) -> None:
        from navmem.policies.astra.prompt import GOAL_IMAGE_TEXT

        self._append(image, GOAL_IMAGE_TEXT)

    def _append(self, rgb: np.ndarray, pose: AgentState | str) -> None:
        """One (pose or label, frame) segment into the memory."""
        import torch

        from navmem.policies.astra.prompt import frame_segment_ids
        from navmem.policies.backbone import frames_to_tensor

        frame = frames_to_tensor(rgb)
        if self._tpf is None:
            self._tpf = int(self.navigator.tokens_per_frame(int(frame.shape[-2]), int(frame.shape[-1])))
        self.memory.append(torch.tensor([frame_segment_ids(self.tokenizer, pose, self._tpf)]), frame)

    def _candidate_frontiers(self, state: AgentState) -> list[tuple[float, float]] | None:
        """The frontiers of the agent's own map (map x, y), nearest first, at most `max_frontiers`."""
        if self.config.max_frontiers <= 0:
            return None
        assert self.map is not None
        x, z = state.position[0], state.position[2]
        pts = [(math.hypot(px - x, pz - z), px, pz) for px, pz in self.map.frontier_centres()]
        pts = sorted(p for p in pts if p[0] >= self.config.min_frontier_distance)[: self.config.max_frontiers]
        return [(px, pz) for _, px, pz in pts]  # map x = world x, map y = world z

    def _decide(self, obs: Observation) -> None:
        import torch

        from navmem.policies.astra.prompt import query_suffix_ids
        from navmem.policies.coordinates import AnswerKind, map_to_world, parse_coordinate

        self._force_decision = False
        self._since_decision = 0
        self._no_answer = True  # until a usable point is parsed below
        self.stats["decisions"] += 1
        state = obs.state
        instruction = None if self.config.instruction_in_prefix else self._instruction
        frontiers = self._candidate_frontiers(state)
        query = torch.tensor([query_suffix_ids(self.tokenizer, instruction=instruction, frontiers=frontiers)])
        decision = self.memory.decide(query, max_new_tokens=self.config.max_new_tokens)
        self.last_answer = self.tokenizer.decode(decision.token_ids, skip_special_tokens=False)
        parsed = parse_coordinate(self.last_answer)
        self.stats["parsed" if parsed.ok else "parse_failures"] += 1
        is_target = parsed.ok and parsed.kind is AnswerKind.TARGET
        doubted = is_target and self.config.target_threshold > 0 and (
            self._target_probability(query) < self.config.target_threshold)
        if doubted:  # read as a frontier decision
            self.stats["targets_doubted"] += 1
            parsed = parse_coordinate("")
        if frontiers and (doubted or (self.config.answer_mode is AnswerMode.CHOICE and not is_target)):
            parsed = self._choose_frontier(query, frontiers)
        if not parsed.ok:
            self._target = None
            return
        point = map_to_world(parsed.x, parsed.y, height=state.position[1])
        snapped = self.planner.snap(point)
        if snapped is None:
            self.stats["unreachable"] += 1
            self._target = None
            return
        is_target = parsed.kind is AnswerKind.TARGET
        self._no_answer = False
        self.stats["targets_named"] += int(is_target)
        self._target = _Target(point=snapped, is_target=is_target)

    def _target_probability(self, query: Any) -> float:
        """P(target kind) against the frontier kind after the query, teacher-forced (`target_threshold`)."""
        if self._kind_prefixes is None:
            from navmem.policies.astra.prompt import kind_prefix_ids

            self._kind_prefixes = list(kind_prefix_ids(self.tokenizer))
        frontier, target = self.memory.score(query, self._kind_prefixes)
        return 0.5 * (1.0 + math.tanh((target - frontier) / 2.0))  # the logistic of the margin, overflow-free

    def _choose_frontier(self, query: Any, frontiers: list[tuple[float, float]]) -> Any:
        """The listed frontier whose answer the model finds likeliest (answer_mode="choice").

        Why: a small model learns *which* frontier long before it learns to copy its digits, so
        scoring the listed answers reads the choice it has learned (a multiple-choice read-out).
        """
        from navmem.policies.astra.prompt import answer_ids
        from navmem.policies.coordinates import AnswerKind, format_answer, parse_coordinate

        answers = [format_answer(AnswerKind.FRONTIER, x, y) for x, y in frontiers]
        scores = self.memory.score(query, [answer_ids(self.tokenizer, a) for a in answers])
        best = int(np.argmax(scores))
        self.stats["chosen"] += 1
        self.last_answer = answers[best]
        return parse_coordinate(answers[best])

    # ---- planning (`navmem.agents.vlm_planner`) -------------------------------------------------
    @property
    def map(self) -> OccupancyMap | None:
        """The agent's own occupancy map of this episode (the planner's)."""
        return self.planner.map

    def _distance_to(self, state: AgentState, point: Vec3) -> float:
        return self.planner.distance_to(state, point, self.episode.goals[self._subgoal].radius)  # type: ignore[union-attr]

    def _plan(self, state: AgentState, point: Vec3) -> Action | None:
        """One step towards `point`, or None when it is reached or cannot be reached."""
        return self.planner.plan(state, point)

    def decision_stats(self) -> dict[str, int]:
        """What the evaluation records of this agent's answers (cumulative since it was built)."""
        keys = ("decisions", "parsed", "parse_failures", "unreachable", "targets_named", "chosen")
        return {k: int(self.stats[k]) for k in keys}

    # ---- helpers -------------------------------------------------------------------------------
    def _require_episode(self) -> GoalSpec:
        if self.episode is None:
            raise NavmemError("agent.act called before agent.reset(episode)")
        return self.episode

    def _sim_config(self) -> SimConfig:
        return self.sim.config if self.sim is not None else self.camera


def build_vlm_agent(
    sim: Simulator | None, seed: int = 0, checkpoint: str | None = None, options: Mapping[str, str] | None = None
) -> VLMAgent:
    """The agent from a saved navigator checkpoint, or — without one — a tiny random navigator.

    The tiny one (`navmem.policies.astra.tiny`) runs closed-loop anywhere and offline; it answers
    noise, so it mostly explores (its parse failures are counted); option `rate` picks its
    compression. Other options set `VLMAgentConfig` fields (`VLM_OPTIONS` lists them all).
    """
    config, rate = parse_vlm_options(options or {}, checkpoint)
    if checkpoint is None:
        from navmem.policies.astra.configuration import DEFAULT_RATE
        from navmem.policies.astra.tiny import tiny_navigator

        navigator = tiny_navigator(rate=DEFAULT_RATE if rate is None else rate, seed=seed)
    else:
        from navmem.policies.astra.trainable import decision_settings
        from navmem.policies.loading import saved_policy_dir, shared_policy

        directory = saved_policy_dir(checkpoint)  # a run, one of its checkpoints, or a saved navigator
        navigator = shared_policy(directory, policy="astra")  # built once per process: the episodes share it
        trained = {k: v for k, v in decision_settings(directory).items() if k not in (options or {})}
        config = replace(config, **trained)  # prompt as the model was trained unless told otherwise
        if navigator.tokenizer is None:
            raise NavmemError(f"checkpoint {checkpoint} has no tokenizer; the vlm agent needs one to prompt the model")
    return VLMAgent(navigator, navigator.tokenizer, sim=sim, config=config, seed=seed)
