"""What a robot gets through `navmem serve` is what the evaluation does in-process, bit for bit.

`navmem eval --agent remote` against a server must write the same metrics.json (and results.jsonl)
bytes as `navmem eval` with the served agent itself; steps over the WebSocket stream equal the
HTTP ones; steps of many episodes batched into one vision-tower call equal each episode alone.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from serve_helpers import episodes_file, serving, tiny_hiermem_checkpoint, tiny_vlm_checkpoint

from navmem.cli.main import main

pytest.importorskip("fastapi")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("serve")
    return {
        "hiermem": tiny_hiermem_checkpoint(root / "hiermem"),
        "vlm": tiny_vlm_checkpoint(root / "vlm"),
        "moveto": episodes_file(root / "moveto", "moveto", 3),
        "objectnav": episodes_file(root / "objectnav", "objectnav", 2),
    }


def _eval(agent_args: list[str], episodes, out, steps: int) -> bytes:
    argv = ["eval", *agent_args, "--episodes", str(episodes), "--out", str(out), "--size", "32",
            "--max-steps", str(steps), "--report-samples", "0", "--seed", "5"]
    assert main(argv) == 0
    return (out / "metrics.json").read_bytes()


@pytest.mark.parametrize(
    "agent, episodes, options",
    [("hiermem", "moveto", []), ("hiermem", "moveto", ["--set", "sample=true"]),
     ("vlm", "objectnav", ["--set", "planner=map", "--set", "max_new_tokens=6"])],
    ids=["hiermem", "hiermem-sampled", "vlm"],
)
def test_remote_eval_writes_the_bytes_of_the_in_process_eval(data, tmp_path, agent, episodes, options) -> None:
    spec = ["--agent", agent, "--checkpoint", str(data[agent]), *options]
    local = _eval(spec, data[episodes], tmp_path / "local", 25)
    with serving(*spec) as server:
        remote = _eval(["--agent", "remote", "--set", f"url={server.url}"], data[episodes], tmp_path / "remote", 25)
    assert remote == local
    assert (tmp_path / "remote" / "results.jsonl").read_bytes() == (tmp_path / "local" / "results.jsonl").read_bytes()
    assert b'"agent": "' + agent.encode() + b'"' in remote  # the served spec is recorded, not "remote"


def _frames(count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) for _ in range(count)]


OPEN = {"episode_id": "e", "goals": [{"instruction": "go to the sofa"}, {"instruction": "then the bed"}],
        "start_position": (0.0, 0.0, 0.0), "camera": {"width": 32, "height": 32}, "instruction": "go"}


def test_stream_async_and_reset_steps_equal_http_steps_and_an_in_process_agent(data) -> None:
    from navmem.agents.base import GoalSpec
    from navmem.agents.hiermem import build_hiermem_agent
    from navmem.client import Client
    from navmem.episode import Goal
    from navmem.sim.base import AgentState, Observation

    frames = _frames(12, 1)
    with serving("--agent", "hiermem", "--checkpoint", str(data["hiermem"])) as server:
        client = Client(server.url)
        http_sid, ws_sid = client.open_episode(**OPEN, seed=4), client.open_episode(**OPEN, seed=4)
        http = [client.step(http_sid, f, subgoal=i // 6)["action"] for i, f in enumerate(frames)]
        with client.stream(ws_sid) as stream:
            replies = [stream.step(f, subgoal=i // 6) for i, f in enumerate(frames)]

        async def through_the_async_client() -> list[int]:
            from navmem.client import AsyncClient

            aclient = AsyncClient(server.url)
            eid = await aclient.open_episode(**{**OPEN, "episode_id": "other"}, seed=1)
            for frame in _frames(5, 99):  # memory the reset must forget
                await aclient.step(eid, frame)
            await aclient.reset_episode(eid, **OPEN, seed=4)
            out = [await aclient.step(eid, f, subgoal=i // 6) for i, f in enumerate(frames)]
            await aclient.close_episode(eid)
            await aclient.aclose()
            assert [r["step"] for r in out] == list(range(12))
            return [r["action"] for r in out]

        assert asyncio.run(through_the_async_client()) == http
    assert [r["action"] for r in replies] == http and [r["step"] for r in replies] == list(range(12))
    agent = build_hiermem_agent(None, 4, str(data["hiermem"]), {})
    agent.reset(GoalSpec("e", "go", (Goal((0, 0, 0), 3.0, "go to the sofa"), Goal((0, 0, 0), 3.0, "then the bed")),
                         (0.0, 0.0, 0.0)))
    blank = np.zeros((32, 32), np.float32)
    local = [int(agent.act(Observation(f, blank, blank.astype(np.int32), AgentState((0, 0, 0), 0.0), subgoal=i // 6)))
             for i, f in enumerate(frames)]
    assert http == local


def test_batched_steps_of_many_episodes_equal_each_episode_alone(data) -> None:
    """Eight episodes stepping together (one vision-tower call per batch) against eight agents alone."""
    from navmem.agents.base import AgentSpec
    from navmem.serve.protocol import OpenEpisode, StepIn
    from navmem.serve.service import ServeLimits, Service
    from navmem.client import encode_image

    episodes, steps = 8, 6
    frames = {s: _frames(steps, 10 + s) for s in range(episodes)}

    async def run(max_batch: int) -> tuple[dict[int, list[int]], int]:
        service = Service(AgentSpec("hiermem", str(data["hiermem"])), ServeLimits(max_batch=max_batch, max_wait=0.05))
        service.start()
        try:
            sids = [(await service.open(OpenEpisode.model_validate({**OPEN, "episode_id": f"e{s}", "seed": s,
                                                                     "start_position": [0.0, 0.0, 0.0]}))).episode
                    for s in range(episodes)]  # fmt: skip

            async def walk(s: int) -> list[int]:
                out = []
                for t in range(steps):
                    request = StepIn.model_validate({"rgb": encode_image(frames[s][t]), "subgoal": t // 4})
                    out.append((await service.step(sids[s], request)).action)
                return out

            actions = await asyncio.gather(*(walk(s) for s in range(episodes)))
            return dict(enumerate(actions)), service.batcher.batches
        finally:
            service.stop()

    batched, batches = asyncio.run(run(16))
    alone, calls = asyncio.run(run(1))
    assert calls == episodes * steps and batches < calls  # batching happened, and only with max_batch > 1
    assert batched == alone


def test_one_language_model_call_for_equal_shapes_equals_each_state_alone(data) -> None:
    """`logits_many` against `action_logits` of twin states, bit for bit: two instructions (two prefix
    lengths), histories of two lengths (two step lengths), so some rows are stacked and some run alone."""
    import torch

    from navmem.agents.hiermem import build_hiermem_agent
    from navmem.policies.hiermem.streaming import HierMemState, logits_many

    policy = build_hiermem_agent(None, 0, str(data["hiermem"]), {}).policy
    plan = [("go to the sofa", 9), ("go to the sofa", 9), ("go to the sofa", 9), ("walk to the red bed now", 9),
            ("walk to the red bed now", 9), ("go to the sofa", 3)]
    twins = []
    for k, (instruction, frames) in enumerate(plan):
        pair = [HierMemState(policy), HierMemState(policy)]
        for state in pair:
            state.reset(instruction)
            for frame in _frames(frames, 50 + k):
                state.push(frame)
        twins.append(pair)
    batched = logits_many([a for a, _ in twins])
    alone = [b.action_logits() for _, b in twins]
    assert all(torch.equal(x, y) for x, y in zip(batched, alone))
    assert [a.stats for a, _ in twins] == [b.stats for _, b in twins]
    assert len({(a._prefix_len, int(a.rest_embeds().shape[0])) for a, _ in twins}) == 3  # three shapes, two stacked
