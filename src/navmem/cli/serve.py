"""`navmem serve`: serve a trained navigator over HTTP and WebSocket (episodes with memory, batching)."""

from __future__ import annotations

import argparse
import sys

from navmem.cli.argtypes import agent_options, float_in, int_in, key_value

HELP = "serve an agent (hiermem, astra/vlm, random) to robots over HTTP and WebSocket, with each episode's memory kept"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of the verb."""
    parser.add_argument("--agent", required=True, help="agent name: hiermem, astra (vlm is an alias), random")
    parser.add_argument("--checkpoint", default=None, help="checkpoint of a trained policy, as for navmem eval")
    parser.add_argument("--set", dest="options", metavar="KEY=VALUE", type=key_value, action="append", default=[],
                        help="an agent option, repeatable, as for navmem eval")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default loopback; any other needs --token-file)")
    parser.add_argument("--port", type=int_in(0, 65535), default=8000, help="port (default 8000; 0 picks a free one)")
    parser.add_argument("--token-file", default=None,
                        help="file holding the bearer token every request must carry (one line, >= 16 characters)")
    parser.add_argument("--max-episodes", type=int_in(1, 100_000), default=64,
                        help="episodes open at once, at most (default 64)")
    parser.add_argument("--idle-timeout", type=float_in(0.001, 86_400.0), default=300.0,
                        help="seconds after which an idle episode expires (default 300)")
    parser.add_argument("--max-episode-steps", type=int_in(1, 1_000_000), default=10_000,
                        help="steps an episode may take between resets (bounds its memory; default 10000)")
    parser.add_argument("--max-batch", type=int_in(1, 1024), default=16,
                        help="steps of different episodes run together at most (1: no batching; default 16)")
    parser.add_argument("--batch-wait-ms", type=float_in(0.0, 1000.0), default=5.0,
                        help="how long a step waits for the other steps in flight (default 5 ms)")


def run(args: argparse.Namespace) -> int:
    """Load the agent, then serve until SIGTERM (exit 0) or Ctrl-C (exit 130)."""
    from navmem.agents.base import AgentSpec
    from navmem.errors import NavmemError
    from navmem.serve.server import check_address, read_token

    options = agent_options(args.options)
    token = read_token(args.token_file)
    check_address(args.host, args.port, token)  # before anything is loaded
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError:
        raise NavmemError("navmem serve needs FastAPI and uvicorn: pip install 'navmem[serve]'") from None
    from navmem.serve.app import create_app
    from navmem.serve.server import serve_forever
    from navmem.serve.service import ServeLimits, Service

    limits = ServeLimits(max_episodes=args.max_episodes, idle_timeout=args.idle_timeout,
                         max_steps=args.max_episode_steps, max_batch=args.max_batch,
                         max_wait=args.batch_wait_ms / 1000.0)  # fmt: skip
    service = Service(AgentSpec(args.agent, args.checkpoint, options), limits)

    def log(message: str) -> None:
        print(f"navmem serve: {args.agent}: {message}", file=sys.stderr, flush=True)

    if service.note:
        log(service.note)
    serve_forever(create_app(service, token), args.host, args.port, log=log)
    log("stopped")
    return 0
