"""`navmem demo`: move-to episodes in a few unseen houses, three baselines and a trained policy, one report.

It generates single-step and 3-segment move-to episodes in val_unseen houses, evaluates the random,
oracle and frontier agents into `OUT/<agent>/` (each a normal, resumable `navmem eval` run), trains
a short `hiermem-cpu` run into `OUT/train/` (`--train-minutes`, its data from train-split houses,
so the demo's houses stay unseen) and evaluates its checkpoint as `OUT/hiermem/`, and writes
`OUT/report.md` comparing them, with the training's loss curve. Rerunning resumes: the episodes are
regenerated deterministically (same bytes), finished agents are skipped, and the training resumes
from its last checkpoint (or is skipped when it finished).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

HELP = "generate a few houses' move-to episodes, evaluate random/oracle/frontier, write a comparison report"

DEFAULT_AGENTS = ("random", "oracle", "frontier")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of the verb (defaults finish in a few minutes on 2 cores)."""
    parser.add_argument("--out", default="runs/demo", help="output directory (default runs/demo)")
    parser.add_argument("--houses", type=int, default=6, help="number of val_unseen houses (default 6)")
    parser.add_argument("--per-house", type=int, default=5, help="single-step episodes per house (default 5)")
    parser.add_argument("--chain-houses", type=int, default=3, help="houses with one 3-segment episode (default 3)")
    parser.add_argument("--segments", type=int, default=3, help="segments of the chained episodes (default 3)")
    parser.add_argument("--agents", default=",".join(DEFAULT_AGENTS), help="comma-separated agent names")
    parser.add_argument("--workers", type=int, default=2, help="evaluation workers (default 2)")
    parser.add_argument("--ray", default=None, metavar="auto|ADDRESS", help="run the workers on Ray (default: local)")
    parser.add_argument("--size", type=int, default=128, help="frame size in pixels (default 128)")
    parser.add_argument("--seed", type=int, default=0, help="episode and agent seed (default 0)")
    parser.add_argument("--max-steps", type=int, default=500, help="step budget per episode (default 500)")
    parser.add_argument("--report-samples", type=int, default=4, help="episodes pictured per agent (default 4)")
    parser.add_argument("--train-minutes", type=float, default=3.0,
                        help="train hiermem-cpu this long and evaluate it too (default 3; 0 skips it)")
    parser.add_argument("--train-houses", type=int, default=60,
                        help="house seeds 0..N-1 whose train-split houses make the training data (default 60)")


# The demo's training: hiermem-cpu on a small cache; the steps fit about 3 minutes on 2 cores, so
# the learning-rate schedule ends with the budget rather than being cut off. Its tower trains from
# scratch: a fresh clone has no pretrained one, and making one takes longer than the demo.
DEMO_TRAIN_SETTINGS = ("policy.backbone=", "data.episodes_per_house=8", "data.eval_per_house=0", "train.steps=1400",
                       "train.eval_every=700", "train.checkpoint_every=700")


def train_demo_policy(args: argparse.Namespace, out: Path) -> Path:
    """Train (or resume) the demo's hiermem-cpu run in `out`; its latest checkpoint."""
    from navmem.config import parse_assignments
    from navmem.errors import NavmemError
    from navmem.train.config import apply_overrides
    from navmem.train.loop import train
    from navmem.train.recipe import resolve_recipe

    if args.train_houses < 5:
        raise NavmemError(f"--train-houses must be >= 5 (one in five houses is held out), got {args.train_houses}")
    latest = out / "checkpoints" / "latest"
    if latest.exists() and (out / "report.md").is_file():
        # a run that ended (its steps or its time budget) is kept: a rerun evaluates the same checkpoint
        return latest
    recipe = resolve_recipe("hiermem-cpu")
    settings = [f"data.houses=0:{args.train_houses}", f"data.seed={args.seed}", *DEMO_TRAIN_SETTINGS]
    recipe = recipe.with_sections(apply_overrides(recipe.sections(), parse_assignments(settings)))
    result = train(recipe, out, minutes=args.train_minutes, progress=sys.stderr.isatty())
    print(f"navmem demo: hiermem-cpu trained to step {result.step} ({result.stopped})", file=sys.stderr, flush=True)
    return latest


def unseen_house_seeds(count: int) -> list[int]:
    """The first `count` house seeds of the val_unseen split."""
    from navmem.scene.splits import split_of

    seeds: list[int] = []
    seed = 0
    while len(seeds) < count:
        if split_of(seed) == "val_unseen":
            seeds.append(seed)
        seed += 1
    return seeds


def make_episodes(args: argparse.Namespace) -> list[Any]:
    """Single-step episodes in every house plus chains in the first few, with unique ids."""
    from dataclasses import replace

    from navmem.data.pipelines.moveto import sample_moveto_episodes

    seeds = unseen_house_seeds(args.houses)
    episodes = list(sample_moveto_episodes(seeds, args.per_house, 1, args.seed, size=args.size))
    if args.chain_houses > 0 and args.segments > 1:
        chains = sample_moveto_episodes(seeds[: args.chain_houses], 1, args.segments, args.seed + 1, size=args.size)
        taken = {e.episode_id for e in episodes}
        for e in chains:
            # The sampler's ids are unique within one call; keep them unique across the two calls.
            episodes.append(e if e.episode_id not in taken else replace(e, episode_id=f"chain_{e.episode_id}"))
    return episodes


def comparison_lines(rows: list[dict[str, Any]]) -> list[str]:
    """A markdown table: one row per agent."""
    lines = [
        "| agent | episodes | success | SPL | oracle success | navigation error (m) | chain sub-goal success |",
        "| --- | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in rows:
        m = r["metrics"]
        subs = ", ".join(f"{s:.2f}" for s in m.get("subgoal_success", [])) or "-"
        ne = "n/a" if m["navigation_error"] is None else f"{m['navigation_error']:.2f}"
        lines.append(
            f"| [{r['agent']}]({r['agent']}/report.md) | {m['num_episodes']} | {m['success_rate']:.3f} | "
            f"{m['spl']:.3f} | {m['oracle_success_rate']:.3f} | {ne} | {subs} |"
        )
    return lines


def set_aside_stale_run(run_dir: Path, config: Any, digest: str, num_episodes: int) -> Path | None:
    """Move an agent's run made for other episodes or settings to `OUT/stale/`, so the demo can rerun.

    The demo owns its output folder, and after an upgrade (a new house generator, say) the episodes
    it regenerates differ from those of the run it left there; `navmem eval` rightly refuses to mix
    the two. Nothing is deleted: the old run keeps its files under a name with its episode hash.
    `digest` is `episodes_sha256` of the episode list. Returns the new place, or None when the run
    is current (or absent).
    """
    from navmem.errors import NavmemError
    from navmem.eval.runfiles import RUN_CONFIG_NAME, check_run_config
    from navmem.eval.runner import run_config_record

    expected = run_config_record(config, digest, num_episodes)
    try:
        check_run_config(run_dir, expected)
        return None
    except NavmemError:
        pass
    try:
        old = json.loads((run_dir / RUN_CONFIG_NAME).read_text(encoding="utf-8")).get("episodes_sha256", "")
    except (OSError, ValueError, AttributeError):
        old = ""
    stale = run_dir.parent / "stale"
    stale.mkdir(exist_ok=True)
    base = f"{run_dir.name}-{str(old)[:12] or 'unknown'}"
    target, n = stale / base, 1
    while target.exists():
        n += 1
        target = stale / f"{base}.{n}"
    run_dir.rename(target)
    print(f"navmem demo: {run_dir} was made for other episodes or settings; moved it to {target}",
          file=sys.stderr, flush=True)
    return target


def run(args: argparse.Namespace) -> int:
    """Generate, evaluate, report."""
    from navmem.agents.base import AgentSpec
    from navmem.episode import save_episodes
    from navmem.errors import NavmemError
    from navmem.eval.backend import default_backend
    from navmem.eval.runner import EvalConfig, episodes_sha256, evaluate
    from navmem.files import atomic_write_json, atomic_write_text
    from navmem.sim.base import SimConfig

    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    known = default_backend().agent_names
    unknown = [a for a in agents if a not in known]
    if not agents or unknown:
        raise NavmemError(f"--agents {args.agents!r}: unknown agent(s) {unknown}; choose from {', '.join(known)}")
    if args.houses < 1 or args.per_house < 1:
        raise NavmemError(f"--houses and --per-house must be >= 1, got {args.houses} and {args.per_house}")
    if not args.train_minutes >= 0:
        raise NavmemError(f"--train-minutes must be >= 0, got {args.train_minutes}")

    out = Path(args.out)
    start = time.perf_counter()
    episodes = make_episodes(args)
    if not episodes:
        raise NavmemError("the sampler found no episodes in the demo houses")
    out.mkdir(parents=True, exist_ok=True)
    episodes_path = out / "episodes.json.gz"
    save_episodes(episodes_path, episodes)
    chains = sum(1 for e in episodes if e.is_multi_step)
    digest = episodes_sha256(episodes)
    print(f"navmem demo: {len(episodes)} episodes ({chains} chained) in {args.houses} houses "
          f"[{time.perf_counter() - start:.1f} s]", file=sys.stderr, flush=True)

    specs: list[Any] = [AgentSpec(a) for a in agents]
    if args.train_minutes > 0:
        t0 = time.perf_counter()
        latest = train_demo_policy(args, out / "train")
        print(f"navmem demo: training [{time.perf_counter() - t0:.1f} s]", file=sys.stderr, flush=True)
        specs.append(AgentSpec("hiermem", checkpoint=str(latest.resolve())))
    rows = []
    for spec in specs:
        agent = spec.name
        t0 = time.perf_counter()
        config = EvalConfig(
            agent=spec, seed=args.seed, max_steps=args.max_steps, sim=SimConfig(width=args.size, height=args.size)
        )
        set_aside_stale_run(out / agent, config, digest, len(episodes))
        metrics = evaluate(episodes_path, out / agent, config, workers=args.workers,
                           report_samples=args.report_samples, ray=args.ray)
        assert metrics is not None  # evaluate returns None only when stopped early
        rows.append({"agent": agent, "metrics": metrics, "seconds": time.perf_counter() - t0})
        print(f"navmem demo: {agent}: success {metrics['success_rate']:.3f}, SPL {metrics['spl']:.3f} "
              f"[{rows[-1]['seconds']:.1f} s]", file=sys.stderr, flush=True)

    lines = [
        "# navmem demo",
        "",
        f"{len(episodes)} move-to episodes ({chains} with {args.segments} segments) in {args.houses} "
        f"val_unseen houses, seed {args.seed}, {args.size}x{args.size} frames, {args.max_steps} steps max.",
        "",
        *comparison_lines(rows),
        "",
    ]
    if (out / "train" / "report.md").is_file():
        lines += ["## Training (hiermem-cpu)", "",
                  f"A {args.train_minutes:g}-minute `hiermem-cpu` run on train-split houses 0-{args.train_houses - 1}: "
                  "[train/report.md](train/report.md).", ""]
        lines += [f"![loss curves](train/{png.name})" for png in sorted((out / "train").glob("*.png"))] + [""]
    for r in rows:
        lines += [f"## {r['agent']}", "", f"Full report: [{r['agent']}/report.md]({r['agent']}/report.md)", ""]
        images = sorted((out / r["agent"] / "report").glob("*_map.png"))
        for img in images[:2]:
            lines += [f"![{r['agent']}: {img.stem}]({r['agent']}/report/{img.name})", ""]
    atomic_write_text(out / "report.md", "\n".join(lines))
    summary = {r["agent"]: {k: r["metrics"][k] for k in ("success_rate", "spl", "oracle_success_rate")} for r in rows}
    atomic_write_json(out / "summary.json", summary)

    print(f"{'agent':<10} {'SR':>6} {'SPL':>6} {'OS':>6} {'NE':>6}")
    for r in rows:
        m = r["metrics"]
        ne = float("nan") if m["navigation_error"] is None else m["navigation_error"]
        print(f"{r['agent']:<10} {m['success_rate']:6.3f} {m['spl']:6.3f} {m['oracle_success_rate']:6.3f} {ne:6.2f}")
    print(f"report: {out / 'report.md'}  ({time.perf_counter() - start:.1f} s)")
    return 0
