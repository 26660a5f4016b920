"""The decision sample's settings: memory banked every k steps, candidate frontiers listed, non-square frames."""

from __future__ import annotations

import json

import pytest

from navmem.data.loaders.coordinate import listed_frontiers
from navmem.data.loaders.samples import SampleTable
from navmem.errors import NavmemError


def _row(kind: str, frontiers, costs, chosen=-1, fallback=False) -> dict:
    extra = {"fallback_frontiers": frontiers, "fallback_agent_costs": costs} if fallback else {
        "frontiers": frontiers, "agent_costs": costs, "chosen": chosen}
    return {"answer_kind": kind, "extra_json": json.dumps(extra)}


def test_frontiers_are_listed_nearest_first_and_keep_the_chosen_one() -> None:
    pts = [[float(i), 0.0] for i in range(6)]
    costs = [5.0, 1.0, 4.0, 2.0, 3.0, 9.0]
    assert listed_frontiers(_row("frontier", pts, costs, chosen=3), 3) == [(1.0, 0.0), (3.0, 0.0), (4.0, 0.0)]
    # the chosen frontier is the farthest: it replaces the last of the nearest
    assert listed_frontiers(_row("frontier", pts, costs, chosen=5), 3) == [(1.0, 0.0), (3.0, 0.0), (5.0, 0.0)]
    # a target decision lists the frontiers that were in view when it was made
    assert listed_frontiers(_row("target", pts, costs, fallback=True), 2) == [(1.0, 0.0), (3.0, 0.0)]
    assert listed_frontiers(_row("frontier", pts, costs, chosen=3), 0) == []


class _Reader:
    samples = [{"sample_id": "s", "episode_id": "e", "pipeline": "frontier", "instruction": "find a sofa",
                "goal_kind": "category", "answer": "a", "answer_kind": "frontier", "answer_x": 0.0, "answer_y": 0.0,
                "memory_frames": list(range(10)), "target_action": 0, "goal_image_frame": -1, "extra_json": "{}"}]


@pytest.mark.parametrize("k, expected", [(1, list(range(10))), (3, [0, 3, 6, 9]), (4, [1, 5, 9]), (20, [9])])
def test_memory_banked_every_k_steps_counts_back_from_the_current_frame(k, expected) -> None:
    table = SampleTable(_Reader(), lambda c, i: True, None, None)
    _, memory = table.row_and_memory(0, 0, 0, None, bank_every=k)
    assert memory == expected and memory[-1] == 9


def test_the_question_lists_frontiers_and_tokenises_segment_by_segment() -> None:
    from navmem.policies.astra.prompt import build_navigation_prompt, frontier_list_text, query_suffix_text
    from navmem.policies.astra.tiny import tiny_tokenizer

    assert frontier_list_text([(1.25, -3.5), (0.0, 2.0)]) == "Frontiers: (1.25, -3.50); (0.00, 2.00)\n"
    assert frontier_list_text([]) == ""
    assert query_suffix_text(frontiers=[(1, 2)]).startswith("Frontiers: (1.00, 2.00)\nWhere should you go next?")
    tok = tiny_tokenizer()
    prompt = build_navigation_prompt(tok, "find a sofa", ["pose x=0.00 y=0.00 heading=0"], 2, "a",
                                     frontiers=[(1.0, 2.0)])
    whole = "".join([
        "<|im_start|>system\n", __import__("navmem.policies.astra.prompt", fromlist=["x"]).DEFAULT_SYSTEM,
        "<|im_end|>\n<|im_start|>user\nInstruction: find a sofa\n",
        "pose x=0.00 y=0.00 heading=0<|vision_start|><|image_pad|><|image_pad|><|vision_end|>\n",
        query_suffix_text(frontiers=[(1.0, 2.0)]), "a<|im_end|>"])
    assert prompt.input_ids.tolist() == tok(whole, add_special_tokens=False)["input_ids"]


def test_non_square_frames_are_generated_at_their_size() -> None:
    from navmem.data.pipelines.frontier import check_simulator, generate_shard
    from navmem.data.pipelines.frontier_config import FrontierConfig
    from navmem.sim.embedded import EmbeddedSimulator

    config = FrontierConfig(size=48, height=64, episodes_per_house=1)
    sim = EmbeddedSimulator(config=config.sim_config())
    shard = generate_shard("house_00003", config, sim)
    frames = next(iter(shard.frames.values()))
    assert frames.shape[1:] == (64, 48, 3)  # height x width, no distortion: rendered at that size
    with pytest.raises(NavmemError, match="asks for size=48: build it with SimConfig.width=48, height=48."):
        check_simulator(sim, 48)
    with pytest.raises(NavmemError, match="height must lie in 8..4096"):
        FrontierConfig(height=3)
    sim.close()
