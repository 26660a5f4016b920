"""An agent that lives on a `navmem serve` server: each episode one episode, each step one request.

`RemoteAgent.reset(goal)` opens an episode with the task (instructions, radii, categories, the
start position; never a goal position), the simulator's camera and body (`SimConfig`), and the
episode's agent seed, so the served agent is the one `navmem eval` would have built for that
episode; `act(obs)` sends the frame — with the depth and pose when the served agent maps — and
returns the server's action. Frames go raw by default, so the server sees every bit the
simulator rendered. The served agent's decision counters come back with every step and are
reported by `decision_stats()`, as the in-process agent reports them.

Options (`--set`): `url` (required), `token_file`, `encoding` (raw, png, jpeg), `timeout` (seconds).
This module needs only the client (`navmem.client`), nothing of the server.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from navmem.agents.base import GoalSpec
from navmem.client import Client
from navmem.config import parse_settings
from navmem.errors import NavmemError
from navmem.sim.base import Action, Observation, SimConfig

OPTION_TYPES: dict[str, type] = {"url": str, "token_file": str, "encoding": str, "timeout": float}
# SimConfig fields the server's Camera takes (the renderer and the navmesh's cell are the simulator's own)
CAMERA_FIELDS = ("width", "height", "hfov_deg", "camera_height", "forward_step", "turn_deg", "agent_radius",
                 "max_depth")  # fmt: skip


def read_token_file(path: str | None) -> str | None:
    """The token in `path` (its first line), None without a path; NavmemError naming an unreadable file."""
    if path is None:
        return None
    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise NavmemError(f"token_file {path}: unreadable ({getattr(exc, 'strerror', None) or exc})") from None
    if not text:
        raise NavmemError(f"token_file {path}: empty")
    return text.splitlines()[0].strip()


def remote_options(options: Mapping[str, str]) -> dict[str, Any]:
    """Typed options of the remote agent; NavmemError for a missing url or a bad value."""
    opts = parse_settings(OPTION_TYPES, options, where="agent 'remote': ")
    if "url" not in opts:
        raise NavmemError("agent 'remote': --set url=http://HOST:PORT of a `navmem serve` server is required")
    if opts.get("encoding", "raw") not in ("raw", "png", "jpeg"):
        raise NavmemError(f"agent 'remote': --set encoding must be raw, png or jpeg, got {opts['encoding']!r}")
    if not 0.0 < opts.get("timeout", 120.0) <= 86_400.0:
        raise NavmemError(f"agent 'remote': --set timeout must lie in (0, 86400] seconds, got {opts['timeout']}")
    return opts


class RemoteAgent:
    """The served agent behind the Agent protocol (module doc)."""

    def __init__(self, client: Client, seed: int = 0, camera: SimConfig = SimConfig(), encoding: str = "raw") -> None:
        """`client` of the server; `seed` is the episode's agent seed; `camera` the simulator's sensor settings."""
        self.client = client
        self.seed = int(seed)
        self.camera = {k: v for k, v in asdict(camera).items() if k in CAMERA_FIELDS}
        self.encoding = encoding
        self.eid: str | None = None
        self.needs: tuple[str, ...] = ()
        self.last_reply: dict[str, Any] = {}
        self._subgoal = -1

    def reset(self, goal: GoalSpec) -> None:
        """Open this episode on the server (closing the previous one)."""
        self.close()
        self.needs = tuple(self.client.agent()["needs"]) if not self.needs else self.needs
        goals = [{"instruction": g.instruction, "radius": float(g.radius),
                  **({"category": g.category} if g.category else {})} for g in goal.goals]  # fmt: skip
        self.eid = self.client.open_episode(
            episode_id=goal.episode_id, goals=goals, start_position=goal.start_position, camera=self.camera,
            instruction=goal.instruction, kind=goal.kind, seed=self.seed, image_goal=goal.image_goal,
        )
        self._subgoal = -1
        self.last_reply = {}

    def act(self, obs: Observation) -> Action:
        """The server's action for this observation."""
        if self.eid is None:
            raise NavmemError("agent.act called before agent.reset(goal)")
        image = obs.info.get("goal_image") if obs.subgoal != self._subgoal else None
        self._subgoal = obs.subgoal
        mapped = "depth" in self.needs
        reply = self.client.step(
            self.eid, obs.rgb, depth=obs.depth if mapped else None,
            pose=(obs.state.position, obs.state.heading) if "pose" in self.needs else None,
            collided=obs.collided, subgoal=obs.subgoal, instruction=obs.instruction, goal_image=image,
            encoding=self.encoding,
        )  # fmt: skip
        self.last_reply = reply
        return Action.parse(int(reply["action"]))

    def decision_stats(self) -> dict[str, int] | None:
        """The served agent's decision counters after the last step (None for agents that keep none)."""
        stats = self.last_reply.get("stats")
        return None if stats is None else {str(k): int(v) for k, v in stats.items()}

    def close(self) -> None:
        """End the current episode, if any (a server already gone is no error here)."""
        if self.eid is not None:
            eid, self.eid = self.eid, None
            try:
                self.client.close_episode(eid)
            except NavmemError:
                pass


def build_remote_agent(sim: Any, seed: int = 0, checkpoint: str | None = None,
                       options: Mapping[str, str] | None = None) -> RemoteAgent:  # fmt: skip
    """The factory's builder: `sim` gives the camera settings (SimConfig() without one)."""
    if checkpoint is not None:
        raise NavmemError(f"agent 'remote' takes no checkpoint (got --checkpoint {checkpoint}): the server has it")
    opts = remote_options(options or {})
    client = Client(opts["url"], read_token_file(opts.get("token_file")), timeout=opts.get("timeout", 120.0))
    camera = getattr(sim, "config", None)
    return RemoteAgent(client, seed=seed, camera=camera if isinstance(camera, SimConfig) else SimConfig(),
                       encoding=opts.get("encoding", "raw"))  # fmt: skip
