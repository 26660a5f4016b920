"""`navmem eval --agent remote`: the usual evaluation, with a `navmem serve` server as the agent.

The run records the *served* spec — the agent name, checkpoint, its content hash and options the
server reports at `GET /v1/agent` — not "remote", so its `run.json` key and `metrics.json` are
those of the same evaluation run in-process (byte for byte, the tests check), and the two are
comparable and resumable as one. Each episode's agent is a `navmem.agents.remote.RemoteAgent`,
one server episode, seeded with the episode's agent seed; the simulator, the episodes and the
scoring stay here.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

from navmem.agents.base import AgentSpec
from navmem.errors import NavmemError
from navmem.eval.backend import Backend, embedded_simulator


def remote_agent(options: Mapping[str, str], spec: AgentSpec, sim: Any, seed: int) -> Any:
    """One episode's remote agent (a module-level function: workers receive it pickled)."""
    from navmem.agents.remote import build_remote_agent

    return build_remote_agent(sim, seed, None, options)


def remote_setup(options: Mapping[str, str]) -> tuple[AgentSpec, str | None, Backend]:
    """The served spec, its checkpoint hash and the backend whose agents are the server's episodes."""
    from navmem.agents.remote import read_token_file, remote_options
    from navmem.client import Client
    from navmem.eval.preflight import check_episodes_playable

    opts = remote_options(options)
    info = Client(opts["url"], read_token_file(opts.get("token_file")), timeout=opts.get("timeout", 120.0)).agent()
    try:
        spec = AgentSpec(str(info["agent"]), info["checkpoint"], {str(k): str(v) for k, v in info["options"].items()})
        sha = info["checkpoint_sha256"]
    except (KeyError, TypeError, AttributeError):
        raise NavmemError(f"{opts['url']}/v1/agent: not the answer of a navmem server ({str(info)[:120]})") from None
    backend = Backend(embedded_simulator, functools.partial(remote_agent, dict(options)), (spec.name,),
                      check_episodes_playable, None)  # fmt: skip
    return spec, sha, backend
