"""Metric functions against hand computation, and aggregation intervals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.tasks.metrics import (
    EpisodeResult,
    SubgoalResult,
    aggregate,
    bootstrap_interval,
    episode_metrics,
    navigation_error,
    oracle_success,
    path_length,
    spl,
    subgoal_successes,
    success,
    wilson_interval,
)


def sub(index=0, dist=1.0, closest=None, stopped=True, radius=3.0, attempted=True, length=0.0, steps=1):
    """A sub-goal record; `closest` defaults to the final distance."""
    return SubgoalResult(
        index=index,
        radius=radius,
        stop_position=(0.0, 0.0, 0.0),
        distance_to_goal=dist,
        min_distance_to_goal=dist if closest is None else closest,
        stopped=stopped,
        path_length=length,
        steps=steps,
        attempted=attempted,
    )


def result(subgoals, trajectory=((0, 0, 0), (3, 0, 0), (3, 0, 4)), shortest=5.0, eid="e0", collisions=0, steps=10):
    traj = tuple(tuple(float(c) for c in p) for p in trajectory)
    return EpisodeResult(eid, "house_00000", tuple(subgoals), traj, (0.0,) * len(traj), collisions, steps, shortest)


def test_path_length_sums_segments():
    # 3 m along x then 4 m along z: 7 m (not the 5 m straight line).
    assert path_length(result([sub()])) == pytest.approx(7.0)
    assert path_length(result([sub()], trajectory=((1, 0, 1),))) == 0.0


@pytest.mark.parametrize(
    "dist, stopped, shortest, expected",
    [
        (1.0, True, 5.0, 5.0 / 7.0),  # walked 7 m where 5 m sufficed
        (1.0, True, 9.0, 1.0),  # walked less than the reference: capped at 1
        (2.99, True, 7.0, 1.0),
        (3.01, True, 5.0, 0.0),  # stopped just outside the radius
        (1.0, False, 5.0, 0.0),  # never called STOP: failure
        (1.0, True, 0.0, 1.0),  # goal within reach at the start
    ],
)
def test_spl_formula(dist, stopped, shortest, expected):
    r = result([sub(dist=dist, stopped=stopped)], shortest=shortest)
    assert spl(r) == pytest.approx(expected)
    assert success(r) == (expected > 0)


def test_oracle_success_and_navigation_error():
    # Passed within 1 m of the goal but stopped 4 m away: oracle success, not success.
    r = result([sub(dist=4.0, closest=1.0)])
    assert oracle_success(r) and not success(r)
    assert navigation_error(r) == 4.0
    assert not oracle_success(result([sub(dist=4.0, closest=3.5)]))


def test_chain_metrics():
    subs = [sub(0, dist=1.0), sub(1, dist=5.0, closest=2.0), sub(2, dist=0.5)]
    r = result(subs, shortest=6.0)
    assert subgoal_successes(r) == [True, False, True]
    assert not success(r) and spl(r) == 0.0
    assert oracle_success(r)  # every sub-goal was approached within 3 m
    assert navigation_error(r) == 0.5  # the last sub-goal
    ok = result([sub(0), sub(1), sub(2, dist=2.0)], shortest=6.0)
    assert success(ok) and spl(ok) == pytest.approx(6.0 / 7.0)
    # An unattempted sub-goal (budget spent) fails even if the agent happens to stand near it.
    cut = result([sub(0), sub(1, stopped=False), sub(2, dist=1.0, stopped=False, attempted=False)])
    assert subgoal_successes(cut) == [True, False, False] and not oracle_success(cut)


def test_record_round_trip():
    r = result([sub(0, length=3.0), sub(1, dist=5.0, closest=2.0, length=4.0)], collisions=2, steps=31)
    rec = r.to_record()
    assert EpisodeResult.from_record(rec) == r
    assert rec["subgoal_successes"] == [True, False]
    assert rec["collisions"] == 2 and rec["steps"] == 31 and rec["path_length"] == pytest.approx(7.0)
    with pytest.raises(NavmemError, match="missing field 'subgoals'"):
        EpisodeResult.from_record({k: v for k, v in rec.items() if k != "subgoals"})


def test_wilson_matches_hand_formula():
    # 8 of 10: p = 0.8, z = 1.96 -> centre (0.8 + 0.19208) / 1.38416, half-width by the textbook formula.
    z = 1.959963984540054
    n, p = 10, 0.8
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    low, high = wilson_interval(8, 10)
    assert low == pytest.approx(centre - half) and high == pytest.approx(centre + half)
    assert low == pytest.approx(0.4902, abs=1e-4) and high == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 5)[0] == 0.0 and wilson_interval(5, 5)[1] == 1.0


def test_bootstrap_interval_close_to_normal_theory():
    values = np.random.default_rng(1).normal(2.0, 1.0, size=400)
    low, high = bootstrap_interval(values)
    sem = values.std(ddof=1) / math.sqrt(len(values))
    assert low == pytest.approx(values.mean() - 1.96 * sem, abs=0.25 * sem)
    assert high == pytest.approx(values.mean() + 1.96 * sem, abs=0.25 * sem)
    assert bootstrap_interval(values) == (low, high)  # fixed seed: deterministic
    assert bootstrap_interval([3.0, 3.0]) == (3.0, 3.0)


def test_aggregate_counts_means_and_order_independence():
    rs = [
        result([sub(dist=1.0)], eid="a", shortest=7.0, collisions=1, steps=10),  # success, SPL 1
        result([sub(dist=4.0, closest=2.0)], eid="b", collisions=3, steps=20),  # oracle only
        result([sub(dist=1.0)], eid="c", shortest=3.5, steps=30),  # success, SPL 0.5
    ]
    agg = aggregate(rs)
    assert agg["num_episodes"] == 3
    assert agg["success"]["mean"] == pytest.approx(2 / 3)
    assert agg["success"]["ci95"] == list(wilson_interval(2, 3))
    assert agg["oracle_success"]["mean"] == 1.0
    assert agg["spl"]["mean"] == pytest.approx((1.0 + 0.0 + 0.5) / 3)
    assert agg["navigation_error"]["mean"] == pytest.approx(2.0)
    assert agg["steps"]["mean"] == 20.0 and agg["collisions"]["mean"] == pytest.approx(4 / 3)
    lo, hi = agg["spl"]["ci95"]
    assert 0.0 <= lo <= agg["spl"]["mean"] <= hi <= 1.0
    assert aggregate(rs[::-1]) == agg
    assert "subgoal_success" not in agg


def test_aggregate_per_subgoal_for_chains():
    chain1 = result([sub(0), sub(1, dist=5.0), sub(2)], eid="c1")
    chain2 = result([sub(0), sub(1), sub(2, dist=9.0)], eid="c2")
    single = result([sub(0, dist=9.0)], eid="s1")
    agg = aggregate([chain1, chain2, single])
    assert [s["mean"] for s in agg["subgoal_success"]] == [1.0, 0.5, 0.5]
    assert [s["count"] for s in agg["subgoal_success"]] == [2, 2, 2]
    assert agg["num_chain_episodes"] == 2
    assert episode_metrics(chain1)["num_subgoals"] == 3


def test_aggregate_empty_is_an_error():
    with pytest.raises(NavmemError, match="no episode results"):
        aggregate([])


def test_by_distance_bins_by_shortest_path_length():
    # Hand-binned: 3.2 and 3.9 m fall in [3, 4); 4.0 m in [4, 5) (bins are closed below); 12 m in
    # [10, 15); 45 m in the open last bin. Empty bins are left out.
    rs = [
        result([sub(dist=1.0)], eid="a", shortest=3.2),  # success
        result([sub(dist=4.0)], eid="b", shortest=3.9),  # failure
        result([sub(dist=1.0)], eid="c", shortest=4.0),  # success
        result([sub(dist=1.0)], eid="d", shortest=12.0),  # success
        result([sub(dist=9.0)], eid="e", shortest=45.0),  # failure
    ]
    rows = aggregate(rs)["by_distance"]
    assert [r["range"] for r in rows] == [[3.0, 4.0], [4.0, 5.0], [10.0, 15.0], [30.0, None]]
    assert [r["count"] for r in rows] == [2, 1, 1, 1]
    assert [r["success"]["mean"] for r in rows] == [0.5, 1.0, 1.0, 0.0]
    assert rows[0]["success"]["ci95"] == list(wilson_interval(1, 2))
    # The walked path is 7 m (the default trajectory): SPL = l / max(7, l) where successful.
    assert rows[0]["spl"]["mean"] == pytest.approx((3.2 / 7.0 + 0.0) / 2)
    assert rows[2]["spl"]["mean"] == pytest.approx(1.0)
    assert sum(r["count"] for r in rows) == len(rs)
