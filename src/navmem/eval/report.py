"""`report.md` of an evaluation run: the metrics table and pictures of a few episodes.

For each sampled episode the report shows a top-down map (reference path green, agent path blue,
start an orange circle, goals magenta squares, where the agent stopped for each sub-goal a small
circle: green when that sub-goal succeeded, red otherwise) and a strip of
first-person frames re-rendered at poses along the agent's trajectory. Samples are chosen
deterministically from the episode ids (evenly spread, chains included when present). Images
are written atomically; a simulator whose `render_topdown` gives no picture gets a text-only report.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from navmem.episode import Episode
from navmem.eval.backend import Backend
from navmem.files import atomic_write_bytes, atomic_write_text, encode_png
from navmem.sim.base import AgentState, Simulator
from navmem.tasks.metrics import EpisodeResult, navigation_error, spl, success

REPORT_NAME = "report.md"
IMAGES_DIR = "report"
FRAMES_PER_STRIP = 6

GREEN = (40, 170, 60)
BLUE = (40, 90, 230)
RED = (220, 40, 40)
START = (250, 160, 0)
GOAL = (230, 0, 200)
BLACK = (0, 0, 0)


def select_samples(results: Sequence[EpisodeResult], k: int) -> list[EpisodeResult]:
    """Up to `k` results spread evenly over the sorted ids, half of them chains when there are some."""
    ordered = sorted(results, key=lambda r: r.episode_id)
    singles = [r for r in ordered if len(r.subgoals) == 1]
    chains = [r for r in ordered if len(r.subgoals) > 1]
    if k <= 0 or not ordered:
        return []
    k_chain = min(len(chains), k // 2 if singles else k)
    k_single = min(len(singles), k - k_chain)
    k_chain = min(len(chains), k - k_single)  # give chains any slots singles could not fill

    def spread(items: list[EpisodeResult], n: int) -> list[EpisodeResult]:
        if n <= 0:
            return []
        idx = sorted({int(round(i)) for i in np.linspace(0, len(items) - 1, n)})
        return [items[i] for i in idx]

    return spread(singles, k_single) + spread(chains, k_chain)


def _safe_name(episode_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", episode_id)


def topdown_image(sim: Simulator, episode: Episode, result: EpisodeResult, px_per_m: int = 40) -> np.ndarray | None:
    """The map of one episode (reference path, agent path, start and goals) in the loaded scene; None without one."""
    paths = []
    if len(episode.reference_path) >= 2:
        paths.append((list(episode.reference_path), GREEN, 4))
    if len(result.trajectory) >= 2:
        paths.append((list(result.trajectory), BLUE, 2))
    # Each marker is drawn twice, black and larger first, so it stands out from furniture colours.
    markers = []

    def mark(p: Any, colour: tuple[int, int, int], radius: int, shape: str) -> None:
        markers.append((tuple(p), BLACK, radius + 2, shape))
        markers.append((tuple(p), colour, radius, shape))

    mark(episode.start_position, START, 7, "circle")
    for goal in episode.goals:
        mark(goal.position, GOAL, 7, "square")
    for sub in result.subgoals:
        if sub.attempted:
            mark(sub.stop_position, GREEN if sub.success else RED, 4, "circle")
    return sim.render_topdown(paths=paths, markers=markers, px_per_m=px_per_m)


def frame_strip(sim: Simulator, result: EpisodeResult, n: int = FRAMES_PER_STRIP, gap: int = 4) -> np.ndarray:
    """First-person RGB frames at `n` poses evenly spaced along the trajectory, side by side."""
    count = len(result.trajectory)
    idx = sorted({int(round(i)) for i in np.linspace(0, count - 1, min(n, count))})
    frames = [
        sim.set_state(AgentState(result.trajectory[i], result.headings[i])).rgb for i in idx
    ]
    h, w = frames[0].shape[:2]
    strip = np.full((h, len(frames) * w + (len(frames) - 1) * gap, 3), 255, dtype=np.uint8)
    for j, frame in enumerate(frames):
        strip[:, j * (w + gap) : j * (w + gap) + w] = frame[..., :3]
    return strip


def _fmt(x: Any) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def metrics_table(metrics: Mapping[str, Any]) -> list[str]:
    """Markdown rows: metric, mean, 95% interval, count."""
    agg = metrics["aggregate"]
    names = [
        ("success rate", "success"),
        ("SPL", "spl"),
        ("oracle success rate", "oracle_success"),
        ("navigation error (m)", "navigation_error"),
        ("path length (m)", "path_length"),
        ("steps", "steps"),
        ("collisions", "collisions"),
    ]
    lines = ["| metric | mean | 95% interval | episodes |", "| --- | ---: | :---: | ---: |"]
    for label, key in names:
        s = agg[key]
        lines.append(f"| {label} | {_fmt(s['mean'])} | [{_fmt(s['ci95'][0])}, {_fmt(s['ci95'][1])}] | {s['count']} |")
    for k, s in enumerate(agg.get("subgoal_success", [])):
        lines.append(
            f"| sub-goal {k + 1} success (chains) | {_fmt(s['mean'])} | "
            f"[{_fmt(s['ci95'][0])}, {_fmt(s['ci95'][1])}] | {s['count']} |"
        )
    return lines


def subtask_table(metrics: Mapping[str, Any]) -> list[str]:
    """Markdown section: sub-task success and SPL, all and split by first visit / revisit (lifelong only)."""
    parts = metrics["aggregate"].get("subtasks")
    if not parts:
        return []
    lines = [
        "## Sub-tasks: first visits and revisits",
        "",
        "A revisit's target was passed or found earlier in the episode (on the sampler's walk).",
        "",
        "| sub-tasks | count | success rate | 95% interval | SPL | 95% interval |",
        "| --- | ---: | ---: | :---: | ---: | :---: |",
    ]
    for key, label in (("all", "all"), ("first_visit", "first visit"), ("revisit", "revisit")):
        p = parts.get(key) or {"count": 0}
        if not p["count"]:
            lines.append(f"| {label} | 0 | n/a | | n/a | |")
            continue
        s, l = p["success"], p["spl"]
        lines.append(f"| {label} | {p['count']} | {_fmt(s['mean'])} | [{_fmt(s['ci95'][0])}, {_fmt(s['ci95'][1])}] | "
                     f"{_fmt(l['mean'])} | [{_fmt(l['ci95'][0])}, {_fmt(l['ci95'][1])}] |")
    return [*lines, ""]


def _range_label(low: float, high: float | None) -> str:
    return f"{low:g} m and more" if high is None else f"{low:g}-{high:g} m"


def distance_table(metrics: Mapping[str, Any]) -> list[str]:
    """Markdown section: success rate and SPL per shortest-path-length bin (empty for old metrics)."""
    rows = metrics["aggregate"].get("by_distance", [])
    if not rows:
        return []
    lines = [
        "## By shortest-path length",
        "",
        "| shortest path | episodes | success rate | 95% interval | SPL |",
        "| --- | ---: | ---: | :---: | ---: |",
    ]
    for row in rows:
        s = row["success"]
        lines.append(
            f"| {_range_label(*row['range'])} | {row['count']} | {_fmt(s['mean'])} | "
            f"[{_fmt(s['ci95'][0])}, {_fmt(s['ci95'][1])}] | {_fmt(row['spl']['mean'])} |"
        )
    return [*lines, ""]


def _answers_line(metrics: Mapping[str, Any]) -> list[str]:
    answers = metrics.get("answers")
    if not answers or not answers.get("decisions"):
        return []
    return [f"- answers: {answers['parsed']}/{answers['decisions']} parsed ({100 * answers['parse_rate']:.1f}%), "
            f"{answers['targets_named']} named the target, {answers['unreachable']} pointed off the map"
            + (f", {answers['chosen']} frontiers read as the likeliest listed one" if answers.get("chosen") else "")]


def write_report(
    run_dir: Path,
    results: Sequence[EpisodeResult],
    metrics: Mapping[str, Any],
    episodes: Mapping[str, Episode],
    backend: Backend,
    config: Any,
    samples: int = 4,
) -> Path:
    """Write `run_dir/report.md` (and its images under `run_dir/report/`); returns the report path."""
    agent = metrics["agent"]
    lines = [
        f"# Evaluation: {agent['agent']}",
        "",
        f"- episodes: {metrics['num_episodes']} (chains: {metrics.get('num_chain_episodes', 0)})",
        f"- seed: {metrics['seed']}, max steps: {agent['max_steps']}, "
        f"frames: {agent['sim']['width']}x{agent['sim']['height']}",
        f"- episode list sha256: `{metrics['episodes_sha256'][:16]}`",
        f"- intervals: rates {metrics['intervals']['rates']}; others {metrics['intervals']['continuous']}",
        *_answers_line(metrics),
        "",
        *metrics_table(metrics),
        "",
        *distance_table(metrics),
        *subtask_table(metrics),
    ]
    chosen = select_samples(results, samples)
    if chosen:
        lines += [
            "## Sample episodes",
            "",
            "Maps: reference path green, agent path blue, start orange circle, goals magenta squares, "
            "where the agent stopped green (sub-goal succeeded) or red. Frames: first-person views at "
            f"{FRAMES_PER_STRIP} poses evenly spaced along the agent's trajectory.",
            "",
        ]
        sim = backend.sim_factory(config.sim)
        try:
            (run_dir / IMAGES_DIR).mkdir(exist_ok=True)
            for result in chosen:
                lines += _sample_section(run_dir, sim, episodes[result.episode_id], result)
        finally:
            sim.close()
    path = run_dir / REPORT_NAME
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _sample_section(run_dir: Path, sim: Simulator, episode: Episode, result: EpisodeResult) -> list[str]:
    """Markdown (and images) for one sampled episode."""
    mark = "success" if success(result) else "failure"
    subs = " ".join("✓" if s.success else "✗" for s in result.subgoals)
    lines = [
        f"### {episode.episode_id} ({episode.scene_id}): {mark}",
        "",
        f"*{episode.instruction}*",
        "",
        f"SPL {spl(result):.3f}, navigation error {navigation_error(result):.2f} m, "
        f"path {sum(s.path_length for s in result.subgoals):.2f} m vs shortest {result.shortest_path_length:.2f} m, "
        f"{result.steps} steps, {result.collisions} collisions, sub-goals {subs}",
        "",
    ]
    sim.reset(episode)  # loads the episode's scene for drawing and re-rendering
    picture = topdown_image(sim, episode, result)
    if picture is None:
        return lines + ["(no pictures: the simulator draws no top-down map)", ""]
    stem = _safe_name(episode.episode_id)
    atomic_write_bytes(run_dir / IMAGES_DIR / f"{stem}_map.png", encode_png(picture))
    atomic_write_bytes(run_dir / IMAGES_DIR / f"{stem}_frames.png", encode_png(frame_strip(sim, result)))
    return lines + [
        f"![top-down map of {episode.episode_id}]({IMAGES_DIR}/{stem}_map.png)",
        "",
        f"![first-person frames of {episode.episode_id}]({IMAGES_DIR}/{stem}_frames.png)",
        "",
    ]
