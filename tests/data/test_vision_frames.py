"""Labelled views (`render_views`): determinism, labels that agree with the scene graph, bad sizes refused."""

from __future__ import annotations

import numpy as np
import pytest

from navmem.data.pipelines.vision_frames import CATEGORY_NAMES, LabelledView, category_index, render_views
from navmem.errors import NavmemError
from navmem.scene.categories import CATEGORIES
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.embedded import EmbeddedSimulator


def test_vocabulary_is_fixed() -> None:
    assert CATEGORY_NAMES[:5] == ("<none>", "wall", "door", "floor", "ceiling")
    assert CATEGORY_NAMES[5:] == tuple(sorted(CATEGORIES))
    assert len(CATEGORY_NAMES) == 56 and len(set(CATEGORY_NAMES)) == 56
    assert category_index("doorframe") == category_index("door")
    with pytest.raises(NavmemError, match="'spaceship'"):
        category_index("spaceship")


def test_deterministic_and_the_same_poses_at_every_size() -> None:
    a = render_views(3, 3, (32, 40), seed=7)
    b = render_views(3, 3, (32, 40), seed=7)
    assert len(a) == 3 and all(isinstance(v, LabelledView) for v in a)
    for x, y in zip(a, b):
        assert x.position == y.position and x.heading == y.heading
        assert np.array_equal(x.rgb, y.rgb) and np.array_equal(x.category, y.category)
        assert np.array_equal(x.depth, y.depth)
    v = a[0]
    assert v.scene_id == "house_00003"
    assert v.rgb.shape == (32, 40, 3) and v.rgb.dtype == np.uint8
    assert v.category.shape == (32, 40) and v.category.dtype == np.uint8
    assert v.depth.shape == (32, 40) and v.depth.dtype == np.float32
    bigger = render_views(3, 3, (48, 48), seed=7)
    assert [(v.position, v.heading) for v in bigger] == [(v.position, v.heading) for v in a]
    other = render_views(3, 3, (32, 40), seed=8)
    assert [v.position for v in other] != [v.position for v in a]


def test_labels_match_the_scene_graph_and_depth_is_positive_where_hit() -> None:
    views = render_views(3, 4, (48, 48), seed=1)
    sim = EmbeddedSimulator(SimConfig(width=48, height=48))
    try:
        sim.load_scene("house_00003")
        graph = sim.scene_graph()
        rng = np.random.default_rng(0)
        seen = set()
        for view in views:
            obs = sim.set_state(AgentState(view.position, view.heading), check=False)
            for r, c in rng.integers(0, 48, size=(64, 2)):
                instance = int(obs.semantic[r, c])
                name = "<none>" if instance < 0 else graph.object(instance).category
                want = {"doorframe": "door"}.get(name, name)
                assert CATEGORY_NAMES[view.category[r, c]] == want
                seen.add(want)
            hit = view.category > 0
            assert hit.any()
            assert np.isfinite(view.depth[hit]).all() and (view.depth[hit] > 0).all()
        assert {"wall", "floor"} <= seen
    finally:
        sim.close()


@pytest.mark.parametrize("size", [(0, 48), (48,), (48, 48.0), (5000, 48), "48", (True, 48)])
def test_a_bad_size_is_refused_by_name(size: object) -> None:
    with pytest.raises(NavmemError, match="size"):
        render_views(3, 1, size, seed=0)  # type: ignore[arg-type]


def test_a_simulator_of_another_size_is_refused() -> None:
    sim = EmbeddedSimulator(SimConfig(width=32, height=32))
    try:
        with pytest.raises(NavmemError, match="size 48x48: the simulator given renders 32x32"):
            render_views(3, 1, (48, 48), seed=0, sim=sim)
        assert len(render_views(3, 2, (32, 32), seed=0, sim=sim)) == 2
    finally:
        sim.close()
    with pytest.raises(NavmemError, match="count"):
        render_views(3, -1, (32, 32), seed=0)
