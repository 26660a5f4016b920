"""The move-to sampler: every A.1 rule over every sampled episode, chains, determinism, splits, errors."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from navmem.cli.main import main
from navmem.data.pipelines.moveto import MoveToConfig, sample_moveto
from navmem.episode import load_episodes
from navmem.errors import NavmemError
from navmem.scene.house import scene_id_for_seed
from navmem.sim.base import Action, AgentState, SimConfig, quaternion_to_heading
from navmem.tasks.goals import EXCLUDED_CATEGORIES

generate = pytest.importorskip("navmem.scene.generate")
embedded = pytest.importorskip("navmem.sim.embedded")

HOUSES = [4, 9]  # both val_unseen
SIZE = 64
CONFIG = MoveToConfig(size=SIZE)


@pytest.fixture(scope="module")
def single() -> tuple:
    return sample_moveto(HOUSES, 3, 1, seed=7, config=CONFIG)


@pytest.fixture(scope="module")
def chains() -> tuple:
    return sample_moveto(HOUSES[:1], 2, 3, seed=7, config=CONFIG)


@pytest.fixture(scope="module")
def sim(single, chains):
    """One simulator that loads each house in turn, created after sampling (the sampler holds its own)."""
    s = embedded.EmbeddedSimulator(SimConfig(width=SIZE, height=SIZE))
    yield s
    s.close()


def _in_house(sim, episode):
    sim.load_scene(episode.scene_id)
    return sim


def _replay(sim, episode) -> list[tuple]:
    """Re-derive every segment independently: view, visible ids, follower rollout; returns per-segment facts."""
    state = AgentState(episode.start_position, quaternion_to_heading(episode.start_rotation))
    facts = []
    for goal in episode.goals:
        obs = sim.set_state(state)
        visible = sorted(int(i) for i in np.unique(obs.semantic) if i >= 0)
        actions = sim.follower.follow(state, goal.position, goal.radius, 150)
        s = state
        path = [s.position]
        for a in actions:
            if a == Action.STOP:
                break
            s, _ = sim.motion.step(s, a)
            if s.position != path[-1]:
                path.append(s.position)
        facts.append((state, visible, actions, s, path, obs.rgb))
        state = s
    return facts


def test_found_requested_counts(single, chains) -> None:
    assert [r.found for r in single.reports] == [3, 3]
    assert chains.reports[0].found == 2
    assert len({e.episode_id for e in single.episodes}) == 6


def test_every_a1_rule_holds(single, chains, sim) -> None:
    for episode in single.episodes + chains.episodes:
        _in_house(sim, episode)
        house = sim.house
        objects = {o.instance_id: o for o in house.objects}
        facts = _replay(sim, episode)
        for k, (goal, (start, visible, actions, end, _path, _rgb)) in enumerate(zip(episode.goals, facts)):
            assert episode.info["visible_ids"][k] == visible
            obj = objects[goal.object_id]
            # Rule: a visible, informative object whose category occurs exactly once in the view.
            assert obj.instance_id in visible
            assert obj.category not in EXCLUDED_CATEGORIES and not obj.is_structural
            cats = Counter(objects[i].category for i in visible if i in objects
                           and objects[i].category not in EXCLUDED_CATEGORIES)
            assert cats[obj.category] == 1
            assert goal.category == obj.category and goal.instruction == f"move to the {obj.category}"
            # Rule: the goal is the object's snapped navigable point, 3-10 m away by geodesic distance.
            assert sim.snap(obj.position) == pytest.approx(goal.position)
            assert sim.navgrid.is_navigable(goal.position)
            if obj.room_id >= 0:  # p* lies in the object's own room, the side it is seen from
                assert house.room_at(goal.position[0], goal.position[2]).room_id == obj.room_id
            d = sim.geodesic_distance(start.position, goal.position)
            assert 3.0 - 0.05 <= d <= 10.0 + 0.05
            assert 3.0 <= goal.geodesic_distance <= 10.0
            assert goal.geodesic_distance == pytest.approx(d, abs=0.1)
            assert goal.radius == 3.0
            # Rule: the follower reaches it within 150 steps.
            assert len(actions) <= 150 and actions[-1] == Action.STOP
            assert sim.geodesic_distance(end.position, goal.position) <= 3.0


def test_chain_composition(single, chains, sim) -> None:
    for episode in single.episodes + chains.episodes:
        n = len(episode.goals)
        assert n == episode.info["segments"]
        assert episode.instruction == "; ".join(g.instruction for g in episode.goals)
        assert episode.geodesic_distance == pytest.approx(sum(g.geodesic_distance for g in episode.goals))
        facts = _replay(_in_house(sim, episode), episode)
        expected = list(facts[0][4])
        for f in facts[1:]:
            assert f[4][0] == expected[-1]  # the next segment starts where the follower stopped
            expected.extend(f[4][1:])
        assert np.allclose(np.array(episode.reference_path), np.array(expected))
        assert len(episode.reference_path) == sum(episode.info["segment_path_lengths"]) - (n - 1)
    assert all(len(e.goals) == 3 for e in chains.episodes)


def test_start_rooms_rotate_over_kinds(single) -> None:
    for seed in HOUSES:
        rooms = [e.info["start_room"] for e in single.episodes if e.scene_id == scene_id_for_seed(seed)]
        assert len(set(rooms)) >= min(2, len(rooms))


def test_frames_are_start_views(single, sim) -> None:
    episode = single.episodes[0]
    facts = _replay(_in_house(sim, episode), episode)
    assert np.array_equal(single.frames[episode.episode_id][0], facts[0][5])


def test_cli_is_deterministic(tmp_path: Path, capsys) -> None:
    args = ["episodes", "--houses", "4:5", "--per-house", "2", "--segments", "2", "--seed", "3", "--size", "48"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    a, b = tmp_path / "a", tmp_path / "b"
    assert (a / "episodes.json.gz").read_bytes() == (b / "episodes.json.gz").read_bytes()
    frames = sorted(p.name for p in (a / "frames").iterdir())
    assert frames == sorted(p.name for p in (b / "frames").iterdir())
    assert all((a / "frames" / f).read_bytes() == (b / "frames" / f).read_bytes() for f in frames)
    episodes = load_episodes(a / "episodes.json.gz")
    assert len(frames) == sum(len(e.goals) for e in episodes)
    for e in episodes:
        assert all((a / rel).is_file() for rel in e.info["frames"])
    assert "2/2 episodes" in capsys.readouterr().out


@pytest.mark.parametrize("houses,split", [("5:5", "all"), ("0:4", "val_unseen"), ("4:5", "train")])
def test_empty_house_range_is_an_error(tmp_path: Path, capsys, houses: str, split: str) -> None:
    out = tmp_path / "out"
    code = main(["episodes", "--houses", houses, "--split", split, "--per-house", "1", "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no house" in err
    assert not out.exists()


def test_bad_house_range(tmp_path: Path, capsys) -> None:
    assert main(["episodes", "--houses", "a:b", "--out", str(tmp_path / "o")]) == 2
    assert "--houses" in capsys.readouterr().err


def test_distance_band_is_honoured() -> None:
    config = MoveToConfig(size=SIZE, min_distance=4.5, max_distance=8.0)
    episodes = sample_moveto(HOUSES[:1], 3, 1, seed=7, config=config).episodes
    assert episodes
    for e in episodes:
        assert 4.5 <= e.goals[0].geodesic_distance <= 8.0
        assert e.info["sampler"]["min_distance"] == 4.5


@pytest.mark.parametrize(
    "low,high,message",
    [("2", "10", "inside the 3 m success radius"), ("6", "5", "must exceed"), ("3", "inf", "finite")],
)
def test_bad_distance_band_is_a_one_line_error(tmp_path: Path, capsys, low: str, high: str, message: str) -> None:
    out = tmp_path / "out"
    args = ["episodes", "--houses", "4:5", "--out", str(out), "--min-distance", low, "--max-distance", high]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert not out.exists()


@pytest.mark.parametrize("flags, expected", [
    (["--houses=-3:2"], "--houses '-3:2': house seeds must lie in 0..2147483647"),
    (["--houses", "0:99999999999999"], "house seeds must lie in 0..2147483647"),
    (["--houses", "0:999999999"], "--houses '0:999999999': 999999999 houses is more than the 100000 one run may sample"),
    (["--houses", "3:1"], "selects no house"),
    (["--houses", "0:1:2"], "expected A:B"),
    (["--houses", "0:2", "--per-house", "1000000000"], "--per-house must lie in 1..10000, got 1000000000"),
    (["--houses", "0:2", "--per-house", "0"], "--per-house must lie in 1..10000, got 0"),
    (["--houses", "0:2", "--segments", "100000"], "--segments must lie in 1..100, got 100000"),
    (["--houses", "0:2", "--segments", "0"], "--segments must lie in 1..100, got 0"),
    (["--houses", "0:2", "--size", "8"], "--size must lie in 16..2048, got 8"),
    (["--houses", "0:2", "--min-distance", "9", "--max-distance", "4"], "must exceed the minimum 9 m"),
], ids=["negative-seed", "huge-seed", "unbounded-range", "reversed-range", "three-parts", "huge-per-house",
        "zero-per-house", "huge-segments", "zero-segments", "tiny-size", "inverted-band"])
def test_episodes_verb_bounds_every_number_before_any_work(tmp_path: Path, capsys, flags: list[str],
                                                          expected: str) -> None:
    """Refused in one line with exit code 2 before a house is built (so at once), nothing written."""
    out = tmp_path / "out"
    assert main(["episodes", *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("navmem episodes: error: ") and expected in err
    assert not out.exists()


@pytest.mark.parametrize("field, value, expected", [
    ("step_cap", 0, "step_cap must be >= 1"),
    ("attempts_per_episode", 0, "attempts_per_episode must be >= 1"),
    ("patience", 0, "patience must be >= 1"),
    ("radius", float("nan"), "radius must be a positive number of metres"),
    ("min_target_fraction", 1.0, "min_target_fraction must lie in [0, 1)"),
    ("size", 0, "size must lie in 8..4096"),
], ids=["step-cap-0", "no-attempts", "no-patience", "nan-radius", "whole-frame-target", "zero-size"])
def test_moveto_configs_that_cannot_yield_a_sample_are_refused(field: str, value, expected: str) -> None:
    with pytest.raises(NavmemError) as info:
        MoveToConfig(**{field: value})
    assert expected in str(info.value) and "\n" not in str(info.value)
