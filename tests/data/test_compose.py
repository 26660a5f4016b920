"""Stage 3 composition: Move-to-Anything's "a, then b" form, the inverse split, eval-only marking, errors."""

from __future__ import annotations

import pytest

from navmem.data.pipelines.compose import compose_episode, compose_instruction, split_composed
from navmem.episode import Episode, Goal
from navmem.errors import NavmemError


def _episode(n: int) -> Episode:
    goals = tuple(Goal((float(i), 0.0, 0.0), instruction=f"move to the thing{i}", object_id=i, category=f"thing{i}")
                  for i in range(n))
    return Episode("ep", "house_00001", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), goals,
                   "; ".join(g.instruction for g in goals), info={"segments": n})


def test_seed_example() -> None:
    assert compose_instruction(["Move to the couch", "move to the tan couch."]) == "Move to the couch, then move to the tan couch"
    parts = ["move to the sofa", "move to the green lamp", "move to the bed in the bedroom"]
    joined = compose_instruction(parts)
    assert joined == "move to the sofa, then move to the green lamp, then move to the bed in the bedroom"
    assert split_composed(joined) == parts


def test_compose_episode_multi_step_is_eval_only() -> None:
    ep = _episode(3)
    out = compose_episode(ep, ["move to the red thing0", "move to the thing1.", "move to the thing2 next to the bed"])
    assert out.instruction == "move to the red thing0, then move to the thing1, then move to the thing2 next to the bed"
    assert [g.instruction for g in out.goals] == ["move to the red thing0", "move to the thing1", "move to the thing2 next to the bed"]
    assert [g.position for g in out.goals] == [g.position for g in ep.goals]  # only the words change
    assert out.info["eval_only"] is True and out.info["stage"] == 3 and out.info["segments"] == 3
    assert out.info["base_instructions"] == ["move to the thing0", "move to the thing1", "move to the thing2"]
    assert ep.info == {"segments": 3}  # the input is not mutated
    assert compose_episode(ep, ["a", "b", "c"], eval_only=False).info["eval_only"] is False


def test_single_segment_is_not_a_composition() -> None:
    out = compose_episode(_episode(1), ["move to the green thing0"])
    assert out.instruction == "move to the green thing0"
    assert out.info["eval_only"] is False and out.info["stage"] == 2


def test_errors() -> None:
    with pytest.raises(NavmemError, match="2 sentences for 3 goals"):
        compose_episode(_episode(3), ["a", "b"])
    with pytest.raises(NavmemError, match="non-empty"):
        compose_instruction(["move to the sofa", "  "])
    with pytest.raises(NavmemError, match="non-empty"):
        compose_instruction([])
    with pytest.raises(NavmemError, match="connective"):
        compose_instruction(["move to the sofa, then move to the bed", "move to the lamp"])
