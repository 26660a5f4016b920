"""House ranges as the command line writes them, and the train / val_unseen split of scene ids."""

from __future__ import annotations

import pytest

from navmem.errors import NavmemError
from navmem.scene.house import scene_id_for_seed
from navmem.scene.splits import MAX_HOUSES, as_scene_ids, houses_of_split, parse_house_range, parse_houses, split_of


def test_split_rule() -> None:
    assert [split_of(s) for s in range(10)] == ["train"] * 4 + ["val_unseen"] + ["train"] * 4 + ["val_unseen"]
    assert [split_of(scene_id_for_seed(s)) for s in range(10)] == [split_of(s) for s in range(10)]
    assert houses_of_split(range(0, 15), "val_unseen") == [4, 9, 14]
    assert houses_of_split(range(3, 6), "train") == [3, 5]
    assert houses_of_split(range(3, 6), "all") == [3, 4, 5]
    with pytest.raises(NavmemError, match="split"):
        houses_of_split(range(3), "test")
    with pytest.raises(NavmemError, match=">= 0"):
        split_of(-1)


def test_house_ranges() -> None:
    assert parse_house_range("3:7") == range(3, 7)
    assert parse_house_range("5") == range(5, 6)
    assert parse_houses("2:5") == ["house_00002", "house_00003", "house_00004"]
    assert len(parse_house_range(f"0:{MAX_HOUSES}")) == MAX_HOUSES
    for text, message in [("3:x", "--houses"), ("1:2:3", "--houses"), ("5:5", "selects no house"),
                          ("-1:3", "must lie in"), (f"0:{MAX_HOUSES + 1}", "more than")]:
        with pytest.raises(NavmemError, match=message):
            parse_house_range(text)


def test_scene_ids_from_seeds_and_ids() -> None:
    assert as_scene_ids([3, "house_00004", "apartment.glb"]) == ["house_00003", "house_00004", "apartment.glb"]
    with pytest.raises(NavmemError, match=">= 0"):
        as_scene_ids([-2])
