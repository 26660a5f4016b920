"""Episode record and its .json.gz files: round trips, determinism, clear errors."""

from __future__ import annotations

import gzip
import json

import pytest

from navmem.episode import Episode, Goal, episodes_to_bytes, load_episodes, save_episodes
from navmem.errors import NavmemError


def _episode(i: int, n_goals: int = 1) -> Episode:
    goals = tuple(
        Goal(position=(1.0 + k, 0.0, -2.5 * k), instruction=f"move to the chair {k}", object_id=10 + k, category="chair")
        for k in range(n_goals)
    )
    return Episode(
        episode_id=f"ep{i}",
        scene_id="house_00003",
        start_position=(0.1, 0.0, 0.2),
        start_rotation=(0.0, 0.3826834323650898, 0.0, 0.9238795325112867),
        goals=goals,
        instruction="; ".join(g.instruction for g in goals),
        reference_path=((0.1, 0.0, 0.2), (0.35, 0.0, 0.2)),
        geodesic_distance=4.25,
        info={"split": "val_unseen"},
    )


def test_round_trip_is_exact(tmp_path):
    episodes = [_episode(0), _episode(1, n_goals=3)]
    path = tmp_path / "episodes.json.gz"
    save_episodes(path, episodes)
    assert load_episodes(path) == episodes
    assert episodes[1].is_multi_step and not episodes[0].is_multi_step


def test_bytes_are_deterministic(tmp_path):
    episodes = [_episode(i) for i in range(3)]
    assert episodes_to_bytes(episodes) == episodes_to_bytes(list(episodes))
    save_episodes(tmp_path / "a.json.gz", episodes)
    save_episodes(tmp_path / "b.json.gz", episodes)
    assert (tmp_path / "a.json.gz").read_bytes() == (tmp_path / "b.json.gz").read_bytes()


def test_habitat_layout():
    data = json.loads(gzip.decompress(episodes_to_bytes([_episode(0)])))
    assert set(data) == {"episodes"}
    assert data["episodes"][0]["goals"][0]["radius"] == 3.0


def test_truncated_file_is_a_clear_error(tmp_path):
    path = tmp_path / "episodes.json.gz"
    save_episodes(path, [_episode(i) for i in range(20)])
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(NavmemError, match="truncated or corrupt"):
        load_episodes(path)


@pytest.mark.parametrize(
    "payload, message",
    [
        (b"not json", "not valid JSON"),
        (b'{"eps": []}', "'episodes' list"),
        (b'{"episodes": [{"episode_id": "a"}]}', "missing field"),
        (b'{"episodes": [{"episode_id": "a", "scene_id": "s", "start_position": [0, 0], '
         b'"start_rotation": [0, 0, 0, 1], "goals": [{"position": [0, 0, 0]}]}]}', "3 numbers"),
    ],
    ids=["not-json", "no-episodes-list", "missing-field", "two-number-position"],
)
def test_malformed_files(tmp_path, payload, message):
    path = tmp_path / "episodes.json"
    path.write_bytes(payload)
    with pytest.raises(NavmemError, match=message):
        load_episodes(path)


def test_missing_file(tmp_path):
    with pytest.raises(NavmemError, match="not found"):
        load_episodes(tmp_path / "nope.json.gz")


def test_duplicate_ids_rejected(tmp_path):
    path = tmp_path / "episodes.json.gz"
    save_episodes(path, [_episode(0), _episode(0)])
    with pytest.raises(NavmemError, match="duplicate episode_id"):
        load_episodes(path)


def test_numbers_are_checked_where_read():
    d = _episode(0).to_dict()
    assert Episode.from_dict(json.loads(json.dumps(d))) == _episode(0)
    for path, value, message in [
        (("goals", 0, "radius"), 0.0, r"goals\[0\].radius must be > 0"),
        (("goals", 0, "geodesic_distance"), float("inf"), "must be finite"),
        (("start_position", 1), 2e5, r"start_position\[1\] must be >= -100000"),
        (("start_rotation", 3), 0.5, "unit quaternion"),
        (("reference_path", 1, 0), float("nan"), r"reference_path\[1\]\[0\] must be finite"),
        (("geodesic_distance",), True, "must be a number, got bool"),
    ]:
        bad = json.loads(json.dumps(d))
        node = bad
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        with pytest.raises(NavmemError, match=message):
            Episode.from_dict(bad, source="x")


def test_saving_a_nan_is_refused_and_leaves_nothing(tmp_path):
    bad = Episode(**{**_episode(0).__dict__, "geodesic_distance": float("nan")})
    with pytest.raises(NavmemError, match="non-finite number"):
        save_episodes(tmp_path / "e.json.gz", [bad])
    assert list(tmp_path.iterdir()) == []


def test_goal_view_points_round_trip_and_are_left_out_when_empty() -> None:
    from navmem.episode import Episode, Goal

    goal = Goal((1.0, 0.0, 1.0), radius=1.0, category="chair", view_points=((2.0, 0.0, 1.0), (0.0, 0.0, 1.5)))
    episode = Episode("e", "s", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (goal, Goal((3.0, 0.0, 3.0))), "go")
    d = episode.to_dict()
    assert "view_points" not in d["goals"][1] and len(d["goals"][0]["view_points"]) == 2
    back = Episode.from_dict(d)
    assert back == episode and back.goals[0].targets == goal.view_points and back.goals[1].targets == ((3.0, 0.0, 3.0),)
