"""Report pieces: sample choice, the metrics table and the frame strip."""

from __future__ import annotations

import numpy as np
from eval_doubles import PlaneSim, WalkerAgent, episode_set

from navmem.eval.report import distance_table, frame_strip, metrics_table, select_samples
from navmem.eval.rollout import run_episode
from navmem.sim.base import SimConfig
from navmem.tasks.metrics import aggregate


def results():
    sim = PlaneSim(SimConfig())
    return [run_episode(sim, WalkerAgent(i), e, max_steps=300) for i, e in enumerate(episode_set())]


def test_select_samples_spreads_and_mixes_chains():
    rs = results()
    chosen = select_samples(rs, 4)
    ids = [r.episode_id for r in chosen]
    assert len(ids) == 4 and len(set(ids)) == 4
    assert sum(len(r.subgoals) > 1 for r in chosen) == 2  # half chains
    assert ids[:2] == ["s000", "s007"]  # first and last single, by id
    assert select_samples(rs, 0) == []
    assert len(select_samples(rs, 50)) == len(rs)
    assert select_samples(rs[::-1], 4) == chosen  # deterministic in the ids, not the order


def test_metrics_table_rows():
    agg = aggregate(results())
    lines = metrics_table({"aggregate": agg})
    assert lines[0].startswith("| metric |")
    assert any(line.startswith("| success rate | ") for line in lines)
    assert sum("sub-goal" in line for line in lines) == 3


def test_distance_table_has_a_row_per_filled_bin():
    agg = aggregate(results())
    lines = distance_table({"aggregate": agg})
    rows = [line for line in lines if line.startswith("| ") and " m" in line.split("|")[1]]
    assert len(rows) == len(agg["by_distance"]) > 0
    assert sum(int(line.split("|")[2]) for line in rows) == agg["num_episodes"]
    assert distance_table({"aggregate": {}}) == []  # metrics written before the breakdown existed


def test_frame_strip_shape_and_content():
    sim = PlaneSim(SimConfig())
    r = results()[0]
    strip = frame_strip(sim, r, n=4, gap=2)
    assert strip.shape == (8, 4 * 8 + 3 * 2, 3) and strip.dtype == np.uint8
    # The double paints each frame with |x| * 10: the last frame shows the trajectory's end.
    x_end = r.trajectory[-1][0]
    assert strip[0, -1, 0] == int(abs(x_end * 10)) % 256
    assert (strip[:, 8:10] == 255).all()  # the gap is white
