"""What the server does, apart from HTTP: open, step, reset and close episodes of the served agent.

The transport (`navmem.serve.app`: HTTP and WebSocket) validates a message into its protocol model
and calls one method here; every refusal is a `ServeError` (status, field, one line). Pictures are
decoded against the episode's camera (`navmem.serve.frames`), the agent's work runs on the model
thread (`navmem.serve.batching`), and an episode's agent sees exactly the `Observation` an
in-process evaluation would hand it: the frame, the depth and pose where it maps, the active
sub-goal and its instruction, an image goal's picture when its sub-goal begins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navmem.agents.base import AgentSpec, GoalSpec
from navmem.episode import Goal
from navmem.errors import NavmemError
from navmem.serve.batching import Batcher
from navmem.serve.engine import AgentMaker, StepResult, act_batch
from navmem.serve.frames import decode_depth, decode_rgb
from navmem.serve.metrics import ServeMetrics
from navmem.serve.protocol import AgentOut, OpenEpisode, ServeError, OpenedOut, StepIn, StepOut
from navmem.serve.registry import LiveEpisode, EpisodeRegistry
from navmem.sim.base import Action, AgentState, Observation, SimConfig


@dataclass(frozen=True)
class ServeLimits:
    """The bounds of one server: episodes, idle time, steps per episode, batching."""

    max_episodes: int = 64
    idle_timeout: float = 300.0
    max_steps: int = 10_000
    max_batch: int = 16
    max_wait: float = 0.005  # seconds a step waits for the others in flight

    def check(self) -> None:
        """NavmemError naming the first bound out of range."""
        if not 1 <= self.max_episodes <= 100_000:
            raise NavmemError(f"--max-episodes must lie in 1..100000, got {self.max_episodes}")
        if not 0.0 < self.idle_timeout <= 86_400.0:
            raise NavmemError(f"--idle-timeout must lie in (0, 86400] seconds, got {self.idle_timeout}")
        if not 1 <= self.max_steps <= 1_000_000:
            raise NavmemError(f"--max-steps must lie in 1..1000000, got {self.max_steps}")
        if not 1 <= self.max_batch <= 1024:
            raise NavmemError(f"--max-batch must lie in 1..1024, got {self.max_batch}")
        if not 0.0 <= self.max_wait <= 1.0:
            raise NavmemError(f"--batch-wait-ms must lie in 0..1000, got {self.max_wait * 1000:g}")


class Service:
    """The served agent's episodes (module doc)."""

    def __init__(self, spec: AgentSpec, limits: ServeLimits = ServeLimits(),
                 checkpoint_sha256: str | None = None) -> None:  # fmt: skip
        """Load the agent (NavmemError for one that cannot be served); call `start()` before use."""
        from navmem.agents.factory import with_run_defaults

        limits.check()
        # the options the checkpoint's run supplies (a calibrated stop threshold), as `navmem eval` takes them
        spec, self.note = with_run_defaults(spec)
        self.spec = spec
        self.limits = limits
        self.maker = AgentMaker(spec)
        if spec.checkpoint is not None and checkpoint_sha256 is None:
            from navmem.eval.config import checkpoint_sha256 as content_hash

            checkpoint_sha256 = content_hash(spec.checkpoint)
        self.checkpoint_sha256 = checkpoint_sha256
        self.store = EpisodeRegistry(limits.max_episodes, limits.idle_timeout, limits.max_steps)
        self.metrics = ServeMetrics()
        self._busy = 0
        self.batcher = Batcher(act_batch, limits.max_batch, limits.max_wait, in_flight=lambda: self._busy)

    def start(self) -> None:
        """Start the model thread."""
        self.batcher.start()

    def stop(self) -> None:
        """Finish queued work and stop the model thread."""
        self.batcher.stop()

    def info(self) -> AgentOut:
        """The served spec, as `navmem eval` records it."""
        return AgentOut(agent=self.spec.name, checkpoint=self.spec.checkpoint, checkpoint_sha256=self.checkpoint_sha256,
                        options=dict(sorted(self.spec.options.items())), needs=list(self.maker.needs),
                        max_episodes=self.limits.max_episodes, max_batch=self.limits.max_batch)  # fmt: skip

    async def open(self, request: OpenEpisode, eid: str | None = None) -> OpenedOut:
        """A new episode (or, with `eid`, that episode reset) for the task of `request`."""
        camera = SimConfig(**request.camera.model_dump())
        size = (camera.height, camera.width)
        image = None if request.image_goal is None else decode_rgb(request.image_goal, "image_goal", size)
        goal = GoalSpec(
            episode_id=request.episode_id,
            instruction=request.instruction,
            # positions are privileged: the served agents never read them, so the robot sends none
            goals=tuple(Goal((0.0, 0.0, 0.0), g.radius, g.instruction, category=g.category) for g in request.goals),
            start_position=tuple(float(v) for v in request.start_position),  # type: ignore[arg-type]
            kind=request.kind,
            image_goal=image,
        )

        def build() -> object:
            agent = self.maker.make(request.seed, camera)
            agent.reset(goal)
            return agent

        try:
            agent = await self.batcher.call(build)
        except NavmemError as exc:
            raise ServeError(422, None, str(exc)) from None
        if eid is None:
            episode = self.store.open(agent, size, self.maker.needs)
        else:
            episode = self.store.replace(eid, agent, size, self.maker.needs)
        self.metrics.episodes_opened += 1
        return OpenedOut(episode=episode.eid, agent=self.spec.name, needs=list(self.maker.needs))

    def check_episode(self, eid: str) -> None:
        """404/410 unless `eid` is open (before a reset builds an agent for it)."""
        self.store.require(eid)

    async def step(self, eid: str, request: StepIn) -> StepOut:
        """One step of episode `eid`."""
        episode = self.store.begin_step(eid)
        self._busy += 1
        counted = False
        try:
            obs = self._observation(episode, request)
            result = await self.batcher.step(episode.agent, obs)
            if isinstance(result, NavmemError):
                raise ServeError(422, None, str(result))
            counted = True
        finally:
            self._busy -= 1
            index = self.store.end_step(episode, counted)
        self.metrics.steps += 1
        return _reply(eid, index, result)

    def close(self, eid: str) -> None:
        """End episode `eid`."""
        self.store.close(eid)

    def render_metrics(self) -> str:
        """`GET /metrics`."""
        batcher = self.batcher
        return self.metrics.render(len(self.store), self.store.expired, batcher.batches, batcher.batched_steps,
                                   batcher.busy_seconds)  # fmt: skip

    def _observation(self, episode: LiveEpisode, request: StepIn) -> Observation:
        height, width = episode.size
        rgb = decode_rgb(request.rgb, "rgb", episode.size)
        if request.depth is not None:
            depth = decode_depth(request.depth, "depth", episode.size)
        elif "depth" in episode.needs:
            raise ServeError(422, "depth", f"depth: agent {self.spec.name!r} maps its surroundings and needs the "
                                           "depth with every step")  # fmt: skip
        else:
            depth = np.zeros((height, width), np.float32)  # unread by this agent
        if request.pose is not None:
            state = AgentState(tuple(request.pose.position), float(request.pose.heading))  # type: ignore[arg-type]
        elif "pose" in episode.needs:
            raise ServeError(422, "pose", f"pose: agent {self.spec.name!r} needs the pose with every step")
        else:
            state = AgentState((0.0, 0.0, 0.0), 0.0)  # unread by this agent
        info = {}
        if request.goal_image is not None:
            info["goal_image"] = decode_rgb(request.goal_image, "goal_image", episode.size)
        return Observation(rgb=rgb, depth=depth, semantic=np.full((height, width), -1, np.int32), state=state,
                           collided=request.collided, instruction=request.instruction, subgoal=request.subgoal,
                           info=info)  # fmt: skip


def _reply(eid: str, index: int, result: StepResult) -> StepOut:
    action = Action.parse(result.action)
    return StepOut(episode=eid, step=index, action=int(action), action_name=action.name.lower(),
                   answer=result.answer, target=result.target, stats=result.stats)  # fmt: skip
