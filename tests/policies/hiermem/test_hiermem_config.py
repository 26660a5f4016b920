"""HierMemConfig: validation, the two readings of M, and the JSON round trip."""

from __future__ import annotations

import pytest

from navmem.errors import NavmemError
from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.layout import group_bounds, history_layout, tokens_per_frame


def test_defaults_are_the_seeds_setting_with_m_as_slots() -> None:
    c = HierMemConfig()
    assert (c.window, c.long_term, c.long_term_unit, c.slot_grid) == (8, 1568, "slots", 1)
    assert c.num_slots == 1568 and c.slot_tokens == 1
    assert c.time_table_size == 8 + 1 + 1568
    assert not c.train_vision_tower  # Move-to-Anything freezes SigLIP


@pytest.mark.parametrize(
    ("unit", "grid", "slots", "tokens"),
    [("slots", 1, 1568, 1568), ("tokens", 1, 1568, 1568), ("slots", 2, 1568, 4 * 1568), ("tokens", 2, 392, 1568)],
    ids=["slots-g1", "tokens-g1", "slots-g2", "tokens-g2"],
)
def test_m_counts_slots_or_tokens(unit: str, grid: int, slots: int, tokens: int) -> None:
    c = HierMemConfig(long_term=1568, long_term_unit=unit, slot_grid=grid)
    assert c.num_slots == slots
    assert c.num_slots * c.slot_tokens == tokens


@pytest.mark.parametrize(
    ("changes", "field"),
    [({"window": -1}, "window"), ({"long_term": 1.5}, "long_term"), ({"aggregator": "max"}, "aggregator"),
     ({"long_term_unit": "frames"}, "long_term_unit"), ({"slot_grid": 0}, "slot_grid"),
     ({"action_words": ("a", "b", "c")}, "action_words"), ({"action_words": ("a", "a", "b", "c")}, "action_words")],
    ids=["window", "long_term", "aggregator", "unit", "slot_grid", "three-words", "repeated-word"],
)  # fmt: skip
def test_bad_settings_are_one_line_errors(changes: dict, field: str) -> None:
    with pytest.raises(NavmemError, match=field) as info:
        HierMemConfig(**changes)
    assert "\n" not in str(info.value)


def test_dict_round_trip_and_bad_dicts() -> None:
    c = HierMemConfig(window=3, long_term=6, aggregator="none", temporal_embedding=False,
                      action_words=("s", "f", "l", "r"))  # fmt: skip
    assert HierMemConfig.from_dict(c.to_dict()) == c
    with pytest.raises(NavmemError, match="unknown field 'windw'"):
        HierMemConfig.from_dict({"windw": 3})
    with pytest.raises(NavmemError, match="window must be an int"):
        HierMemConfig.from_dict({"window": "3"})
    with pytest.raises(NavmemError, match="temporal_embedding must be true or false"):
        HierMemConfig.from_dict({"temporal_embedding": 1})


@pytest.mark.parametrize(("n", "slots"), [(0, 4), (3, 4), (4, 4), (5, 4), (17, 4), (100, 7), (9, 0)],
                         ids=["empty", "fewer", "equal", "one-more", "many", "hundred", "no-slots"])  # fmt: skip
def test_groups_cover_the_past_in_order_evenly(n: int, slots: int) -> None:
    groups = group_bounds(n, slots)
    assert len(groups) == min(n, slots)
    if groups:
        assert groups[0][0] == 0 and groups[-1][1] == n
        assert all(a[1] == b[0] for a, b in zip(groups, groups[1:]))
        sizes = [e - s for s, e in groups]
        assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1


def test_history_layout_counts() -> None:
    s = tokens_per_frame(32, 8)  # 4x4 patches → 2x2 after pooling
    assert s == 4 and tokens_per_frame(384, 14) == 196  # Move-to-Anything's 196 tokens a frame at 384²
    lay = history_layout(10, window=3, slots=4, tokens_per_frame=s, slot_tokens=1)
    assert (lay.short_frames, lay.older_frames, len(lay.groups)) == (4, 6, 4)
    assert lay.short_tokens == 4 * s + 1 and lay.long_tokens == 4
    short = history_layout(2, window=3, slots=4, tokens_per_frame=s, slot_tokens=4)
    assert (short.short_frames, short.long_tokens) == (2, 0)
    with pytest.raises(NavmemError, match="current frame"):
        history_layout(0, 3, 4, s, 1)
