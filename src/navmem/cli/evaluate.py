"""`navmem eval`: evaluate an agent on an episode file into a resumable run directory."""

from __future__ import annotations

import argparse
import json
import sys
import time

from navmem.cli.argtypes import agent_options, int_in, key_value

HELP = "evaluate an agent on episodes (resumable, parallel); writes results.jsonl, metrics.json, report.md"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of the verb."""
    parser.add_argument("--agent", required=True,
                        help="agent name: random, oracle, frontier, frontier-memory, frontier-random, "
                             "astra (AstraNav-Memory's navigator; vlm is an alias), hiermem (Move-to-Anything's), "
                             "remote (a navmem serve server: --set url=... [--set token_file=...])")
    parser.add_argument("--checkpoint", default=None,
                        help="checkpoint of a trained policy (astra, hiermem); run.json records it with a content hash")
    parser.add_argument("--set", dest="options", metavar="KEY=VALUE", type=key_value, action="append", default=[],
                        help="an agent option, repeatable (e.g. --set decide_every=4); a wrong key lists the valid ones")
    parser.add_argument("--episodes", required=True, help="episodes file (.json.gz or .json)")
    parser.add_argument("--out", required=True, help="run directory; rerunning the same command resumes it")
    parser.add_argument("--workers", type=int_in(1, 256), default=1,
                        help="parallel workers, one simulator each (default 1)")
    parser.add_argument("--ray", default=None, metavar="auto|ADDRESS",
                        help="run the workers on Ray: 'auto' starts a local instance, ADDRESS joins a cluster")
    parser.add_argument("--seed", type=int_in(0, 2**63 - 1), default=0,
                        help="run seed; each episode's agent seed derives from it")
    parser.add_argument("--max-steps", type=int_in(1, 100_000), default=500,
                        help="step budget per episode (default 500)")
    parser.add_argument("--max-steps-per-subgoal", type=int_in(1, 100_000), default=None,
                        help="a sub-goal's own step budget (lifelong episodes: a lost sub-task ends there, failed)")
    parser.add_argument("--report-samples", type=int_in(0, 1000), default=4, help="episodes pictured in report.md")
    parser.add_argument("--size", type=int_in(16, 2048), default=128,
                        help="frame width (and height, without --height) in pixels, 16..2048 (default 128)")
    parser.add_argument("--height", type=int_in(16, 2048), default=None,
                        help="frame height when not square, e.g. --size 352 --height 400 (astra-cpu's frames)")
    parser.add_argument("--renderer", default="auto", choices=("auto", "gl", "numpy"), help="renderer backend")


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the evaluation and print the headline metrics."""
    from navmem.agents.base import AgentSpec
    from navmem.errors import NavmemError
    from navmem.eval.config import EvalConfig
    from navmem.eval.runner import evaluate
    from navmem.sim.base import SimConfig

    options = agent_options(args.options)
    spec, sha, backend = AgentSpec(args.agent, args.checkpoint, options), None, None
    if args.agent == "remote":  # the server's agent, recorded as it would be in-process (navmem.eval.remote)
        from navmem.eval.remote import remote_setup

        if args.checkpoint is not None:
            raise NavmemError(f"--agent remote takes no --checkpoint (got {args.checkpoint}): the server has it")
        spec, sha, backend = remote_setup(options)
    config = EvalConfig(
        agent=spec,
        checkpoint_sha256=sha,
        seed=args.seed,
        max_steps=args.max_steps,
        max_steps_per_subgoal=args.max_steps_per_subgoal,
        sim=SimConfig(width=args.size, height=args.height or args.size, renderer=args.renderer),
    )
    start = time.perf_counter()
    metrics = evaluate(
        args.episodes,
        args.out,
        config,
        workers=args.workers,
        ray=args.ray,
        report_samples=args.report_samples,
        backend=backend,
        log=lambda msg: print(f"navmem eval: {msg}", file=sys.stderr, flush=True),
    )
    assert metrics is not None  # None only for stop_after runs, which the CLI does not make
    headline = {
        k: metrics[k] for k in ("num_episodes", "success_rate", "spl", "oracle_success_rate", "navigation_error")
    }
    if "subgoal_success" in metrics:
        headline["subgoal_success"] = metrics["subgoal_success"]
    headline["seconds"] = round(time.perf_counter() - start, 2)
    print(json.dumps(headline))
    return 0
