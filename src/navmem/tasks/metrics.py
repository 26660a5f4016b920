"""Navigation metrics: the per-episode record and pure functions over it.

Definitions follow VLN-CE / Habitat:

- **success**: the agent called STOP with the geodesic distance to the goal within the goal's
  radius. A chain succeeds only if every sub-goal does; running out of steps is a failure.
- **SPL** (Anderson et al. 2018): ``S * l / max(p, l)`` with ``l`` the episode's shortest-path
  length (for chains the sum over segments, as the sampler stores it) and ``p`` the length of the
  path the agent actually walked.
- **oracle success**: the agent came within the radius at some step, stop or not. For chains,
  every sub-goal must have been approached within its radius while it was the active sub-goal.
- **navigation error**: geodesic distance to the goal where the episode ended (for chains, to the
  last sub-goal).

Aggregation (`aggregate`) reports a mean and a 95% interval per metric: the Wilson score interval
for rates (success, oracle success, per-sub-goal success), which behaves at 0 and 1 where the
normal approximation does not, and a percentile bootstrap with a fixed seed for continuous
metrics (SPL, navigation error, path length, steps, collisions), so the same results always give
the same interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from navmem.errors import NavmemError

Vec3 = tuple[float, float, float]

Z_95 = 1.959963984540054  # two-sided 95% quantile of the standard normal
BOOTSTRAP_SEED = 0
BOOTSTRAP_RESAMPLES = 2000

RATE_METRICS = ("success", "oracle_success")
CONTINUOUS_METRICS = ("spl", "navigation_error", "path_length", "steps", "collisions")

# Shortest-path-length bins (metres) for the breakdown in `aggregate`. Move-to goals lie 3-10 m away
# and a goal just past the 3 m radius is easy even for a random walker, so a headline success rate
# means little without its split by distance; chains sum their segments and land in the upper bins.
DISTANCE_BIN_EDGES = (0.0, 3.0, 4.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, math.inf)


@dataclass(frozen=True)
class SubgoalResult:
    """How one (sub-)goal went. `attempted` is False when the step budget ran out before it began."""

    index: int
    radius: float
    stop_position: Vec3
    distance_to_goal: float  # geodesic, where the sub-goal ended
    min_distance_to_goal: float  # geodesic, the closest the agent came while this sub-goal was active
    stopped: bool  # the agent called STOP (rather than running out of steps)
    path_length: float
    steps: int
    attempted: bool = True
    start_distance: float | None = None  # geodesic, where the sub-goal began (the l of its own SPL)
    revisit: bool | None = None  # lifelong episodes: the target was passed or found earlier

    @property
    def spl(self) -> float:
        """This sub-goal's own SPL, from where it began (GOAT-Bench's per-sub-task SPL); 0 without a start distance."""
        if not self.success or self.start_distance is None:
            return 0.0
        if self.start_distance <= 0.0:
            return 1.0
        return float(self.start_distance / max(self.path_length, self.start_distance))

    @property
    def success(self) -> bool:
        """STOP called within the radius (geodesic)."""
        return self.attempted and self.stopped and self.distance_to_goal <= self.radius

    @property
    def oracle_success(self) -> bool:
        """Came within the radius at some step while active."""
        return self.attempted and self.min_distance_to_goal <= self.radius


@dataclass(frozen=True)
class EpisodeResult:
    """The outcome of one episode: per sub-goal records and the whole trajectory."""

    episode_id: str
    scene_id: str
    subgoals: tuple[SubgoalResult, ...]
    trajectory: tuple[Vec3, ...]  # positions, starting with the start position
    headings: tuple[float, ...]  # one per trajectory entry
    collisions: int
    steps: int
    shortest_path_length: float
    agent_stats: dict[str, int] | None = None  # counts a policy agent reports (answers decided, parsed, ...)

    def to_record(self) -> dict[str, Any]:
        """The JSON line of `results.jsonl`: headline metrics first, then the raw record."""
        record: dict[str, Any] = {"episode_id": self.episode_id, "scene_id": self.scene_id}
        record.update(episode_metrics(self))
        record["subgoal_successes"] = subgoal_successes(self)
        record["trajectory"] = [list(p) for p in self.trajectory]
        record["headings"] = list(self.headings)
        record["subgoals"] = [
            {
                "index": s.index,
                "radius": s.radius,
                "stop_position": list(s.stop_position),
                "distance_to_goal": s.distance_to_goal,
                "min_distance_to_goal": s.min_distance_to_goal,
                "stopped": s.stopped,
                "path_length": s.path_length,
                "steps": s.steps,
                "attempted": s.attempted,
                "success": s.success,
                **({} if s.start_distance is None else {"start_distance": s.start_distance, "spl": s.spl}),
                **({} if s.revisit is None else {"revisit": s.revisit}),
            }
            for s in self.subgoals
        ]
        if self.agent_stats is not None:
            record["agent_stats"] = dict(sorted(self.agent_stats.items()))
        return record

    @staticmethod
    def from_record(record: Mapping[str, Any], source: str = "<record>") -> EpisodeResult:
        """Inverse of `to_record`; NavmemError naming `source` on a malformed record."""
        try:
            subgoals = tuple(
                SubgoalResult(
                    index=int(s["index"]),
                    radius=float(s["radius"]),
                    stop_position=_vec3(s["stop_position"]),
                    distance_to_goal=float(s["distance_to_goal"]),
                    min_distance_to_goal=float(s["min_distance_to_goal"]),
                    stopped=bool(s["stopped"]),
                    path_length=float(s["path_length"]),
                    steps=int(s["steps"]),
                    attempted=bool(s.get("attempted", True)),
                    start_distance=None if s.get("start_distance") is None else float(s["start_distance"]),
                    revisit=None if s.get("revisit") is None else bool(s["revisit"]),
                )
                for s in record["subgoals"]
            )
            return EpisodeResult(
                episode_id=str(record["episode_id"]),
                scene_id=str(record["scene_id"]),
                subgoals=subgoals,
                trajectory=tuple(_vec3(p) for p in record["trajectory"]),
                headings=tuple(float(h) for h in record["headings"]),
                collisions=int(record["collisions"]),
                steps=int(record["steps"]),
                shortest_path_length=float(record["shortest_path_length"]),
                agent_stats=None if record.get("agent_stats") is None
                else {str(k): int(v) for k, v in record["agent_stats"].items()},
            )
        except KeyError as exc:
            raise NavmemError(f"{source}: result record is missing field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise NavmemError(f"{source}: malformed result record ({exc})") from None


def _vec3(v: Any) -> Vec3:
    x, y, z = (float(c) for c in v)
    return (x, y, z)


def success(result: EpisodeResult) -> bool:
    """Every sub-goal ended by STOP within its radius."""
    return bool(result.subgoals) and all(s.success for s in result.subgoals)


def path_length(result: EpisodeResult) -> float:
    """Length of the walked path: the sum of straight segments between consecutive positions."""
    points = np.asarray(result.trajectory, dtype=np.float64).reshape(-1, 3)
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def spl(result: EpisodeResult) -> float:
    """Success weighted by (normalised inverse) path length, Anderson et al. 2018."""
    if not success(result):
        return 0.0
    shortest = result.shortest_path_length
    walked = path_length(result)
    if shortest <= 0.0:
        # A goal already within reach at the start: any successful stop is optimal.
        return 1.0
    return float(shortest / max(walked, shortest))


def oracle_success(result: EpisodeResult) -> bool:
    """Came within every sub-goal's radius at some point while it was active."""
    return bool(result.subgoals) and all(s.oracle_success for s in result.subgoals)


def navigation_error(result: EpisodeResult) -> float:
    """Geodesic distance to the (last) goal where the episode ended."""
    if not result.subgoals:
        raise NavmemError(f"episode {result.episode_id!r}: result has no sub-goals")
    return float(result.subgoals[-1].distance_to_goal)


def subgoal_successes(result: EpisodeResult) -> list[bool]:
    """Success of each sub-goal in order (unattempted ones are failures)."""
    return [s.success for s in result.subgoals]


def episode_metrics(result: EpisodeResult) -> dict[str, Any]:
    """All scalar metrics of one episode, keyed as in `results.jsonl`."""
    return {
        "success": success(result),
        "spl": spl(result),
        "oracle_success": oracle_success(result),
        "navigation_error": navigation_error(result),
        "path_length": path_length(result),
        "shortest_path_length": float(result.shortest_path_length),
        "steps": int(result.steps),
        "collisions": int(result.collisions),
        "num_subgoals": len(result.subgoals),
    }


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial rate (95% by default)."""
    if n <= 0:
        raise NavmemError("wilson_interval: need at least one trial")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def bootstrap_interval(
    values: Sequence[float], resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED
) -> tuple[float, float]:
    """Percentile bootstrap 95% interval of the mean, with a fixed seed (deterministic)."""
    data = np.asarray(values, dtype=np.float64)
    if data.size == 0:
        raise NavmemError("bootstrap_interval: need at least one value")
    if not np.all(np.isfinite(data)):
        # An unreachable end position (inf) makes the mean infinite; say so rather than resample.
        mean = float(data.mean())
        return (mean, mean)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, data.size, size=(resamples, data.size))
    means = data[idx].mean(axis=1)
    low, high = np.quantile(means, [0.025, 0.975])
    return (float(low), float(high))


def _summary(values: Sequence[float], rate: bool) -> dict[str, Any]:
    arr = np.asarray(values, dtype=np.float64)
    if rate:
        low, high = wilson_interval(int(arr.sum()), int(arr.size))
        method = "wilson"
    else:
        low, high = bootstrap_interval(arr)
        method = "bootstrap"
    return {"count": int(arr.size), "mean": float(arr.mean()), "ci95": [low, high], "interval": method}


def aggregate(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Count, mean and 95% interval per metric over `results` (order-independent)."""
    if not results:
        raise NavmemError("aggregate: no episode results to aggregate")
    # Sort so that bootstrap resampling sees the same sequence whatever order results came in.
    ordered = sorted(results, key=lambda r: r.episode_id)
    rows = [episode_metrics(r) for r in ordered]
    out: dict[str, Any] = {"num_episodes": len(rows)}
    for name in RATE_METRICS:
        out[name] = _summary([float(row[name]) for row in rows], rate=True)
    for name in CONTINUOUS_METRICS:
        out[name] = _summary([float(row[name]) for row in rows], rate=False)
    # Per-sub-goal success for chains: index k over the episodes that have a k-th sub-goal.
    chains = [r for r in ordered if len(r.subgoals) > 1]
    if chains:
        depth = max(len(r.subgoals) for r in chains)
        out["subgoal_success"] = [
            _summary([float(r.subgoals[k].success) for r in chains if len(r.subgoals) > k], rate=True)
            for k in range(depth)
        ]
        out["num_chain_episodes"] = len(chains)
    out["by_distance"] = by_distance(ordered)
    subtasks = subtask_summary(ordered)
    if subtasks:
        out["subtasks"] = subtasks
    answers = answer_summary(ordered)
    if answers:
        out["answers"] = answers
    return out


def answer_summary(results: Sequence[EpisodeResult]) -> dict[str, Any] | None:
    """How a model's answers went, summed over episodes (agents that report `decisions` and `parsed`)."""
    stats = [r.agent_stats for r in results if r.agent_stats and "decisions" in r.agent_stats]
    if not stats:
        return None
    decisions = sum(s["decisions"] for s in stats)
    parsed = sum(s.get("parsed", 0) for s in stats)
    out: dict[str, Any] = {"episodes": len(stats), "decisions": decisions, "parsed": parsed,
                           "parse_rate": parsed / decisions if decisions else None}
    for key in ("unreachable", "targets_named", "chosen"):
        out[key] = sum(s.get(key, 0) for s in stats)
    return out


def subtask_summary(results: Sequence[EpisodeResult]) -> dict[str, Any] | None:
    """Success and per-sub-goal SPL over every sub-goal, and split into first visits and revisits.

    Only for episodes whose sub-goals carry the revisit flag (the lifelong benchmark); None otherwise.
    Each sub-goal counts once, so an episode with more sub-goals weighs more, as in GOAT-Bench.
    """
    flagged = [s for r in sorted(results, key=lambda r: r.episode_id) for s in r.subgoals if s.revisit is not None]
    if not flagged:
        return None

    def part(items: list[SubgoalResult]) -> dict[str, Any]:
        if not items:
            return {"count": 0}
        return {"count": len(items), "success": _summary([float(s.success) for s in items], rate=True),
                "spl": _summary([s.spl for s in items], rate=False)}

    return {"all": part(flagged), "first_visit": part([s for s in flagged if not s.revisit]),
            "revisit": part([s for s in flagged if s.revisit])}


def by_distance(results: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
    """Success rate and SPL per shortest-path-length bin (`DISTANCE_BIN_EDGES`), empty bins left out.

    Each row: `range` [low, high) in metres (high is None for the open last bin), `count`, and the
    `success` and `spl` summaries with their 95% intervals, as in `aggregate`.
    """
    rows: list[dict[str, Any]] = []
    edges = DISTANCE_BIN_EDGES
    ordered = sorted(results, key=lambda r: r.episode_id)
    for low, high in zip(edges[:-1], edges[1:]):
        inside = [r for r in ordered if low <= r.shortest_path_length < high]
        if not inside:
            continue
        rows.append({
            "range": [low, None if math.isinf(high) else high],
            "count": len(inside),
            "success": _summary([float(success(r)) for r in inside], rate=True),
            "spl": _summary([spl(r) for r in inside], rate=False),
        })
    return rows
