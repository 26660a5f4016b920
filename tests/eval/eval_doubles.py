"""Test doubles for the evaluation harness: an open-plane simulator and two simple agents.

Module-level factories so spawned workers can unpickle them (pytest puts this folder on sys.path,
and spawned children inherit the parent's sys.path).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from navmem.agents.base import AgentSpec, GoalSpec
from navmem.episode import Episode, Goal
from navmem.errors import NavmemError
from navmem.eval.backend import Backend
from navmem.sim.base import Action, AgentState, Observation, SimConfig, forward_vector, quaternion_to_heading

HALF = 20.0  # the plane is the square |x|, |z| <= HALF; moves that would leave it are blocked


class PlaneSim:
    """A walled square plane: geodesic distance is the straight-line distance on the floor."""

    house = None

    def __init__(self, config: SimConfig = SimConfig()) -> None:
        self.config = config
        self._state = AgentState((0.0, 0.0, 0.0), 0.0)
        self.closed = False
        self.resets: list[str] = []
        self.loads: list[str] = []
        self.scene_id: str | None = None

    def _obs(self, collided: bool = False) -> Observation:
        x, _, z = self._state.position
        rgb = np.full((8, 8, 3), int(abs(x * 10)) % 256, dtype=np.uint8)
        return Observation(
            rgb=rgb,
            depth=np.zeros((8, 8), np.float32),
            semantic=np.zeros((8, 8), np.int32),
            state=self._state,
            collided=collided,
        )

    def load_scene(self, scene_id: str) -> None:
        self.scene_id = scene_id
        self.loads.append(scene_id)

    def reset(self, episode: Episode) -> Observation:
        self.load_scene(episode.scene_id)
        self.resets.append(episode.scene_id)
        self._state = AgentState(tuple(episode.start_position), quaternion_to_heading(episode.start_rotation))
        return self._obs()

    def step(self, action: Action) -> Observation:
        action = Action.parse(action)
        h = self._state.heading
        if action == Action.TURN_LEFT:
            h += math.radians(self.config.turn_deg)
        elif action == Action.TURN_RIGHT:
            h -= math.radians(self.config.turn_deg)
        collided = False
        pos = self._state.position
        if action == Action.MOVE_FORWARD:
            new = np.asarray(pos) + self.config.forward_step * forward_vector(h)
            if abs(new[0]) <= HALF and abs(new[2]) <= HALF:
                pos = (float(new[0]), 0.0, float(new[2]))
            else:
                collided = True
        self._state = AgentState(pos, h)
        return self._obs(collided)

    def set_state(self, state: AgentState) -> Observation:
        self._state = state
        return self._obs()

    def state(self) -> AgentState:
        return self._state

    def geodesic_distance(self, a: Sequence[float], b: Sequence[float]) -> float:
        targets = [b] if isinstance(b[0], (int, float)) else list(b)
        return min(math.hypot(a[0] - t[0], a[2] - t[2]) for t in targets)

    def snap(self, p: Sequence[float], max_distance: float = 1.5) -> tuple[float, float, float] | None:
        if abs(p[0]) > HALF + max_distance or abs(p[2]) > HALF + max_distance:
            return None
        return (float(np.clip(p[0], -HALF, HALF)), 0.0, float(np.clip(p[2], -HALF, HALF)))

    def render_topdown(self, paths=(), markers=(), px_per_m: float = 40.0, show_navigable: bool = False,
                       labels: bool = False) -> None:  # noqa: ANN001
        return None  # no picture of a plane: the report is text-only

    def close(self) -> None:
        self.closed = True


class WalkerAgent:
    """Turns towards the active sub-goal and walks; with probability `wobble` it turns at random."""

    def __init__(self, seed: int, wobble: float = 0.25, margin: float = 0.5) -> None:
        self.rng = np.random.default_rng(seed)
        self.wobble = wobble
        self.margin = margin
        self.episode: GoalSpec | None = None
        self.seen: list[tuple[int, str, tuple[str, ...]]] = []

    def reset(self, episode: GoalSpec) -> None:
        self.episode = episode

    def act(self, obs: Observation) -> Action:
        assert self.episode is not None
        self.seen.append((obs.subgoal, obs.instruction, tuple(obs.info.get("chain", ()))))
        goal = self.episode.goals[obs.subgoal]
        x, _, z = obs.state.position
        gx, _, gz = goal.position
        if math.hypot(gx - x, gz - z) < goal.radius - self.margin:
            return Action.STOP
        if self.rng.random() < self.wobble:
            return Action(int(self.rng.integers(1, 4)))
        want = math.atan2(-(gx - x), -(gz - z))  # heading whose forward vector points at the goal
        diff = (want - obs.state.heading + math.pi) % (2 * math.pi) - math.pi
        if abs(diff) > math.radians(8):
            return Action.TURN_LEFT if diff > 0 else Action.TURN_RIGHT
        return Action.MOVE_FORWARD


class ScriptAgent:
    """Plays a fixed list of actions (anything, valid or not), then STOPs."""

    def __init__(self, actions: Sequence[object]) -> None:
        self.actions = list(actions)
        self.i = 0

    def reset(self, episode: GoalSpec) -> None:
        self.i = 0

    def act(self, obs: Observation) -> object:
        self.i += 1
        return self.actions[self.i - 1] if self.i <= len(self.actions) else Action.STOP


class CrashAgent(ScriptAgent):
    """A buggy agent: its first action raises."""

    def __init__(self) -> None:
        super().__init__([])

    def act(self, obs: Observation) -> object:
        raise ZeroDivisionError("agent bug")


def plane_sim(config: SimConfig) -> PlaneSim:
    """Simulator factory of the test backend."""
    return PlaneSim(config)


def plane_agent(spec: AgentSpec, sim: PlaneSim, seed: int) -> object:
    """Agent factory of the test backend: "walker" or "spinner" (never stops)."""
    name = spec.name
    if name == "walker":
        return WalkerAgent(seed)
    if name == "spinner":
        return ScriptAgent([Action.TURN_LEFT] * 10_000)
    if name == "jumper":
        return ScriptAgent([Action.MOVE_FORWARD, "jump"])
    if name == "crasher":
        return CrashAgent()
    raise NavmemError(f"unknown agent {name!r}")


BACKEND = Backend(plane_sim, plane_agent, ("walker", "spinner", "jumper", "crasher"))


def make_episode(
    episode_id: str,
    goals: Sequence[tuple[float, float]],
    start: tuple[float, float] = (0.0, 0.0),
    scene: str = "house_00001",
    radius: float = 3.0,
) -> Episode:
    """An episode on the plane: straight-line distances summed as its geodesic distance."""
    pts = [start, *goals]
    dist = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:]))
    return Episode(
        episode_id=episode_id,
        scene_id=scene,
        start_position=(start[0], 0.0, start[1]),
        start_rotation=(0.0, 0.0, 0.0, 1.0),
        goals=tuple(
            Goal(position=(g[0], 0.0, g[1]), radius=radius, instruction=f"move to thing {k}")
            for k, g in enumerate(goals)
        ),
        instruction="; ".join(f"move to thing {k}" for k in range(len(goals))),
        reference_path=tuple((p[0], 0.0, p[1]) for p in pts),
        geodesic_distance=dist,
    )


def episode_set(n_single: int = 8, n_chain: int = 3) -> list[Episode]:
    """A deterministic mix of single-step and 3-segment episodes over three scenes."""
    rng = np.random.default_rng(7)
    out = []
    for i in range(n_single):
        g = rng.uniform(-12, 12, size=2)
        out.append(make_episode(f"s{i:03d}", [(float(g[0]), float(g[1]))], scene=f"house_{i % 3:05d}"))
    for i in range(n_chain):
        gs = [tuple(float(v) for v in rng.uniform(-12, 12, size=2)) for _ in range(3)]
        out.append(make_episode(f"c{i:03d}", gs, scene=f"house_{i % 2:05d}"))
    return out
