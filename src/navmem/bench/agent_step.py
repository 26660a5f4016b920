"""vlm agent step cost: milliseconds a step on one episode, split into decisions, memory, planning and mapping.

The compressed-memory agent (`navmem.agents.vlm`) bounds every closed-loop evaluation of astra
(the Table 4 grid runs hundreds of episodes), so this times it on one episode, the way a profile
would, and says where the time goes. Each run plays the episode from the start with the agent
reset (greedy decoding: every run takes the same actions), and the phases are timed around the
agent's own methods:

- `decide_ms`: the model's decisions (the question appended, the answer generated and read);
- `bank_ms`: frames put into the memory (vision tower + compressor + one language-model pass);
- `plan_ms`: the local planner (fast marching on the agent's map, or the simulator's follower);
- `map_ms`: integrating each depth frame into the agent's occupancy map;
- `step_ms`: the whole `act`, these and the rest (the simulator's own step is not in it).

Every figure is per step of the run, the median over `--repeats` runs with min and max beside it.
`--compare-replanning` alternates runs whose map planner marches at every step with runs that
reuse a field while the map changed only beyond the path (`navmem.sim.field_reuse`), checks that
both take the same actions, and reports their paired ratio.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

from navmem.bench.timing import MIN_REPEATS, Timing, paired_ratio
from navmem.errors import NavmemError

PHASES = ("decide", "bank", "plan", "map")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `navmem bench agent`."""
    parser.add_argument("--episodes", required=True, help="episodes file (.json.gz or .json)")
    parser.add_argument("--episode", type=int, default=0, help="index of the episode to play (default 0)")
    parser.add_argument("--checkpoint", default=None, help="astra checkpoint (default: the tiny random navigator)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="an agent option, repeatable (as navmem eval's)")
    parser.add_argument("--max-steps", type=int, default=100, help="step budget of the episode (default 100)")
    parser.add_argument("--size", type=int, default=352, help="frame width in pixels (default 352, astra-cpu's)")
    parser.add_argument("--height", type=int, default=400, help="frame height in pixels (default 400)")
    parser.add_argument("--repeats", type=int, default=MIN_REPEATS, help=f"runs of the episode (at least {MIN_REPEATS})")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--compare-replanning", action="store_true",
                        help="alternate always-replanning runs with field-reusing ones (paired, same actions)")


class _PhaseTimer:
    """Seconds spent in wrapped callables, per phase name."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def wrap(self, obj: Any, attr: str, phase: str) -> None:
        """Replace `obj.attr` by a timed call of it (the time adds up under `phase`)."""
        inner: Callable[..., Any] = getattr(obj, attr)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds[phase] = self.seconds.get(phase, 0.0) + time.perf_counter() - t0

        setattr(obj, attr, timed)


def _play(sim: Any, agent: Any, episode: Any, max_steps: int, reuse: bool) -> tuple[dict[str, float], list[Any], int]:
    """One run: seconds per phase, the actions, the number of decisions."""
    from navmem.eval.rollout import run_episode
    from navmem.sim.occupancy import OccupancyMap

    timer = _PhaseTimer()
    actions: list[Any] = []
    inner_act, inner_reset = agent.act, agent.reset

    def act(obs: Any) -> Any:
        actions.append(inner_act(obs))
        return actions[-1]

    def reset(goal: Any) -> None:
        inner_reset(goal)
        agent.planner.map.reuse_fields = reuse
        timer.wrap(agent.planner.map, "integrate", "map")

    agent.act, agent.reset = act, reset
    decisions = int(agent.stats["decisions"])
    timer.wrap(agent, "act", "step")
    timer.wrap(agent, "_decide", "decide")
    timer.wrap(agent, "_append", "bank")
    for name in ("plan", "explore", "distance_to"):  # `snap` belongs to a decision
        timer.wrap(agent.planner, name, "plan")
    try:
        run_episode(sim, agent, episode, max_steps=max_steps)
    finally:
        for name in ("act", "reset", "_decide", "_append"):
            agent.__dict__.pop(name, None)
        for name in ("plan", "explore", "distance_to"):
            agent.planner.__dict__.pop(name, None)
        if isinstance(agent.planner.map, OccupancyMap):
            agent.planner.map.__dict__.pop("integrate", None)
    return timer.seconds, actions, int(agent.stats["decisions"]) - decisions


def _ms(runs: list[tuple[dict[str, float], int]], phase: str) -> Timing:
    return Timing.of([seconds.get(phase, 0.0) * 1e3 / max(1, steps) for seconds, steps in runs])


def _line(runs: list[tuple[dict[str, float], int]], **extra: Any) -> dict[str, Any]:
    line: dict[str, Any] = dict(extra)
    for phase in ("step", *PHASES):
        t = _ms(runs, phase)
        line[f"{phase}_ms"], line[f"{phase}_min_ms"], line[f"{phase}_max_ms"] = (
            round(t.median, 2), round(t.min, 2), round(t.max, 2))
    return line


def run(args: argparse.Namespace) -> int:
    """Play the episode `--repeats` times and print one JSON line (two and a ratio with --compare-replanning)."""
    import torch

    from navmem.agents.base import AgentSpec
    from navmem.agents.factory import build_agent, canonical_name
    from navmem.episode import load_episodes
    from navmem.eval.backend import embedded_simulator
    from navmem.sim.base import SimConfig

    episodes = load_episodes(args.episodes)
    if not 0 <= args.episode < len(episodes):
        raise NavmemError(f"--episode {args.episode}: the file holds {len(episodes)} episode(s)")
    options = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise NavmemError(f"--set {item!r}: expected KEY=VALUE")
        options[key] = value
    torch.set_num_threads(max(1, args.threads))
    episode = episodes[args.episode]
    spec = AgentSpec(canonical_name("vlm"), args.checkpoint, options)
    sim = embedded_simulator(SimConfig(width=args.size, height=args.height))
    try:
        agent = build_agent(spec, sim, 0)
        _play(sim, agent, episode, min(args.max_steps, 8), True)  # warm-up: first calls pay one-off costs
        repeats = max(args.repeats, MIN_REPEATS)
        arms = (False, True) if args.compare_replanning else (True,)
        runs: dict[bool, list[tuple[dict[str, float], int]]] = {arm: [] for arm in arms}
        actions: dict[bool, list[Any]] = {}
        decisions = 0
        for _ in range(repeats):
            for arm in arms:
                seconds, acts, decisions = _play(sim, agent, episode, args.max_steps, arm)
                runs[arm].append((seconds, len(acts)))
                if actions.setdefault(arm, acts) != acts:
                    raise NavmemError("two runs of the same episode took different actions: the agent is not deterministic")
    finally:
        sim.close()
    common = {"episode_id": episode.episode_id, "steps": runs[True][0][1], "decisions": decisions, "repeats": repeats,
              "threads": torch.get_num_threads(), "checkpoint": args.checkpoint, "options": options}
    if not args.compare_replanning:
        print(json.dumps(_line(runs[True], **common)), flush=True)
        return 0
    for arm in arms:
        print(json.dumps(_line(runs[arm], **common, replanning="reuse" if arm else "always")), flush=True)
    ratio = paired_ratio([s["step"] for s, _ in runs[True]], [s["step"] for s, _ in runs[False]])
    same = actions[True] == actions[False]
    print(json.dumps({"summary": True, "step_reuse_over_always": round(ratio.median, 3),
                      "step_reuse_over_always_min": round(ratio.min, 3),
                      "step_reuse_over_always_max": round(ratio.max, 3), "same_actions": same}), flush=True)
    return 0 if same else 1
