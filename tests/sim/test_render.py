"""The two renderers: known geometry against hand computation, contracts, agreement, fallback."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.scene.house import Box, House, Room, SceneObject
from navmem.sim import renderer as renderer_mod
from navmem.sim.base import AgentState, SimConfig
from navmem.sim.render_numpy import NumpyRenderer
from navmem.sim.camera import AMBIENT, DIFFUSE, LIGHT_DIR, RendererUnavailableError
from navmem.sim.renderer import make_renderer


def _gl_available() -> bool:
    try:
        import moderngl

        moderngl.create_standalone_context(backend="egl").release()
        return True
    except Exception:
        return False


HAS_GL = _gl_available()
RENDERERS = ["numpy", pytest.param("gl", marks=pytest.mark.skipif(not HAS_GL, reason="no EGL context here"))]

WALL_ID, FLOOR_ID, LEFT_ID, YAWED_ID = 10, 11, 12, 13
WALL_COLOR = (0.8, 0.3, 0.2)


def _obj(iid: int, category: str, boxes: list[Box]) -> SceneObject:
    return SceneObject(iid, category, "red", "wood", 0, (0.0, 0.0, 0.0), 0.0, (1.0, 1.0, 1.0), tuple(boxes))


def _house(objects: list[SceneObject]) -> House:
    return House(0, (Room(0, "test", (-20.0, -20.0, 20.0, 20.0)),), (), tuple(objects), 2.5, (-20.0, -20.0, 20.0, 20.0))


def wall_house(distance: float = 3.0) -> House:
    """A wall whose near face lies `distance` m ahead (-z), a floor slab, a cube to the left."""
    return _house([
        _obj(WALL_ID, "wall", [Box((0.0, 1.25, -distance - 0.1), (6.0, 1.25, 0.1), 0.0, WALL_COLOR)]),
        _obj(FLOOR_ID, "floor", [Box((0.0, -0.05, 0.0), (6.0, 0.05, 6.0), 0.0, (0.5, 0.5, 0.5))]),
        _obj(LEFT_ID, "chair", [Box((-1.5, 1.25, -2.0), (0.3, 0.3, 0.3), 0.4, (0.1, 0.8, 0.1))]),
    ])


def _make(name: str, house: House, **cfg: object) -> renderer_mod.Renderer:
    return make_renderer(house, SimConfig(renderer=name, **cfg))


@pytest.mark.parametrize("name", RENDERERS)
def test_shapes_and_dtypes(name: str) -> None:
    r = _make(name, wall_house(), width=40, height=24, hfov_deg=70.0)
    rgb, depth, sem = r.render(AgentState((0.0, 0.0, 0.0), 0.0))
    r.close()
    assert rgb.shape == (24, 40, 3) and rgb.dtype == np.uint8
    assert depth.shape == (24, 40) and depth.dtype == np.float32
    assert sem.shape == (24, 40) and sem.dtype == np.int32
    assert rgb.flags.writeable and depth.flags.writeable and sem.flags.writeable


@pytest.mark.parametrize("name", RENDERERS)
def test_wall_ahead_depth_id_and_shading(name: str) -> None:
    r = _make(name, wall_house(3.0), width=32, height=32)
    rgb, depth, sem = r.render(AgentState((0.0, 0.0, 0.0), 0.0))
    r.close()
    c = 16
    assert sem[c, c] == WALL_ID
    # z-depth of a plane facing the camera is the same in every pixel that sees it
    assert depth[c, c] == pytest.approx(3.0, abs=1e-4)
    assert np.allclose(depth[sem == WALL_ID], 3.0, atol=1e-4)
    # the face seen has outward normal +z; shading is colour x (ambient + diffuse max(0, n.L))
    lit = AMBIENT + DIFFUSE * max(0.0, float(LIGHT_DIR[2]))
    expected = np.rint(np.array(WALL_COLOR) * lit * 255.0)
    assert np.abs(rgb[c, c].astype(float) - expected).max() <= 1.0
    # the cube at x = -1.5 shows only in the left half of the image
    cols = np.nonzero((sem == LEFT_ID).any(axis=0))[0]
    assert cols.size > 0 and cols.max() < 16


@pytest.mark.parametrize("name", RENDERERS)
def test_odd_height_horizon_row_sees_the_wall(name: str) -> None:
    """With an odd height the middle row's rays are level: they still meet the wall."""
    r = _make(name, wall_house(3.0), width=9, height=33)
    _, depth, sem = r.render(AgentState((0.0, 0.0, 0.0), 0.0))
    r.close()
    assert sem[16, 4] == WALL_ID and depth[16, 4] == pytest.approx(3.0, abs=1e-4)


@pytest.mark.parametrize("name", RENDERERS)
@pytest.mark.parametrize("base_y", [0.0, 0.4])
def test_floor_rows_match_pinhole_geometry(name: str, base_y: float) -> None:
    """Below the horizon, row j sees the floor at z-depth (base y + camera_height) / -y_j (pixel centres)."""
    cfg = SimConfig(width=16, height=32, hfov_deg=60.0, renderer=name)
    r = make_renderer(wall_house(30.0), cfg)
    _, depth, sem = r.render(AgentState((0.0, base_y, 0.0), 0.0))
    r.close()
    tan_v = math.tan(math.radians(30.0)) * 32 / 16
    for j in range(20, 32):
        y = (1.0 - 2.0 * (j + 0.5) / 32) * tan_v
        assert sem[j, 8] == FLOOR_ID
        assert depth[j, 8] == pytest.approx((base_y + 1.25) / -y, rel=1e-4)


@pytest.mark.parametrize("name", RENDERERS)
def test_heading_turns_the_camera_left(name: str) -> None:
    """At heading pi/2 the agent faces -x: a wall 2 m away along -x fills the view."""
    house = _house([_obj(WALL_ID, "wall", [Box((-2.1, 1.25, 0.0), (0.1, 1.25, 5.0), 0.0, WALL_COLOR)])])
    r = _make(name, house, width=16, height=16)
    _, depth, sem = r.render(AgentState((0.0, 0.0, 0.0), math.pi / 2))
    r.close()
    assert sem[8, 8] == WALL_ID and depth[8, 8] == pytest.approx(2.0, abs=1e-4)


@pytest.mark.parametrize("name", RENDERERS)
def test_yawed_box_presents_its_corner(name: str) -> None:
    """A unit cube turned 45 degrees, centred 5 m ahead, is nearest at its corner: 5 - sqrt(2)."""
    house = _house([_obj(YAWED_ID, "box", [Box((0.0, 1.25, -5.0), (1.0, 1.0, 1.0), math.pi / 4, WALL_COLOR)])])
    r = _make(name, house, width=64, height=64)
    rgb, depth, sem = r.render(AgentState((0.0, 0.0, 0.0), 0.0))
    r.close()
    assert sem[32, 31] == YAWED_ID and sem[32, 32] == YAWED_ID
    # the faces recede at 45 degrees from the corner: along the ray of column i (x = x_i * t) the
    # hit is at z-depth t = (5 - sqrt 2) + |x_i| t
    for i in (26, 31, 32, 37):
        x_i = 2.0 * (i + 0.5) / 64 - 1.0  # tan(45 deg) = 1
        assert depth[32, i] == pytest.approx((5.0 - math.sqrt(2.0)) / (1.0 - abs(x_i)), rel=1e-5)
    # the two faces either side of the corner face different ways: different shades
    assert not np.array_equal(rgb[32, 24], rgb[32, 40])


@pytest.mark.parametrize("name", RENDERERS)
def test_nothing_hit_and_far_clip(name: str) -> None:
    """No hit: max_depth, id -1, black. A hit beyond max_depth: depth clips, the id stays."""
    house = _house([_obj(WALL_ID, "wall", [Box((0.0, 1.25, -15.1), (3.0, 0.5, 0.1), 0.0, WALL_COLOR)])])
    r = _make(name, house, width=32, height=32, max_depth=10.0)
    rgb, depth, sem = r.render(AgentState((0.0, 0.0, 0.0), 0.0))
    r.close()
    assert sem[16, 16] == WALL_ID and depth[16, 16] == pytest.approx(10.0)
    assert sem[0, 0] == -1 and depth[0, 0] == pytest.approx(10.0) and not rgb[0, 0].any()
    assert depth.max() <= 10.0


@pytest.mark.parametrize("name", RENDERERS)
def test_camera_inside_a_box_does_not_see_it(name: str) -> None:
    house = _house([
        _obj(LEFT_ID, "cabinet", [Box((0.0, 1.0, 0.0), (1.0, 1.0, 1.0), 0.0, (0.2, 0.2, 0.2))]),
        _obj(WALL_ID, "wall", [Box((0.0, 1.25, -4.1), (6.0, 1.25, 0.1), 0.0, WALL_COLOR)]),
    ])
    r = _make(name, house, width=16, height=16)
    _, depth, sem = r.render(AgentState((0.0, 0.0, 0.0), 0.0))
    r.close()
    assert LEFT_ID not in sem
    assert sem[8, 8] == WALL_ID and depth[8, 8] == pytest.approx(4.0, abs=1e-4)


@pytest.mark.parametrize("name", RENDERERS)
def test_deterministic_and_fresh_arrays(name: str, house: House) -> None:
    state = AgentState((2.0, 0.0, 2.5), 0.8)
    r1, r2 = _make(name, house, width=48, height=32), _make(name, house, width=48, height=32)
    first = r1.render(state)
    r1.render(AgentState((7.0, 0.0, 6.0), -2.0))  # must not overwrite the arrays already returned
    again, other = r1.render(state), r2.render(state)
    r1.close()
    r2.close()
    for a, b, c in zip(first, again, other):
        assert np.array_equal(a, b) and np.array_equal(a, c)


def _agreement_house(house: House) -> House:
    """A generated house when the generator exists, else the hand-built multi-room one."""
    try:
        from navmem.scene.generate import generate_house
    except ImportError:
        return house
    return generate_house(3)


def _agreement(scene: House, size: int, poses: int, seed: int) -> tuple[float, float, float]:
    """(semantic agreement over all pixels, worst per-pose median |depth diff|, mean |rgb diff|)."""
    cfg = SimConfig(width=size, height=size)
    gl = make_renderer(scene, SimConfig(**{**cfg.__dict__, "renderer": "gl"}))
    ref = NumpyRenderer(scene, cfg)
    rng = np.random.default_rng(seed)
    x0, z0, x1, z1 = scene.bounds
    same, total, depth_med, rgb_err = 0, 0, [], []
    for _ in range(poses):
        state = AgentState((rng.uniform(x0 + 0.3, x1 - 0.3), 0.0, rng.uniform(z0 + 0.3, z1 - 0.3)),
                           rng.uniform(-math.pi, math.pi))
        a, b = gl.render(state), ref.render(state)
        same += int((a[2] == b[2]).sum())
        total += a[2].size
        depth_med.append(float(np.median(np.abs(a[1] - b[1]))))
        rgb_err.append(float(np.mean(np.abs(a[0].astype(int) - b[0].astype(int)))))
    gl.close()
    return same / total, max(depth_med), float(np.mean(rgb_err))


@pytest.mark.skipif(not HAS_GL, reason="no EGL context here")
def test_gl_and_numpy_agree_over_random_poses(house: House) -> None:
    # The issue asks for 99%. Wall boxes no longer overlap (tests/scene), so there is no z-fighting
    # left; the residue is pixels on silhouette edges, which the rasteriser and the ray caster sample
    # a hair apart: 99.97% here, against 99.6% while walls overlapped at junctions.
    sem, depth_med, rgb_err = _agreement(_agreement_house(house), 64, 50, seed=11)
    assert sem >= 0.999
    assert depth_med <= 0.01
    assert rgb_err < 2.0  # same shading formula: only rasterisation noise differs


@pytest.mark.skipif(not HAS_GL, reason="no EGL context here")
def test_gl_and_numpy_agree_on_a_large_house_at_full_size() -> None:
    from navmem.scene.generate import generate_house

    sem, depth_med, rgb_err = _agreement(generate_house(1, num_rooms=12), 128, 50, seed=12)
    assert sem >= 0.999 and depth_med <= 0.01 and rgb_err < 2.0  # measured 99.999%


def test_auto_falls_back_to_numpy_with_one_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    import navmem.sim.render_gl as render_gl

    def no_egl(*args: object, **kwargs: object) -> None:
        raise RendererUnavailableError("cannot create an EGL OpenGL context (forced by the test)")

    monkeypatch.setattr(render_gl.GLRenderer, "__init__", no_egl)
    monkeypatch.setattr(renderer_mod, "_fallback_warned", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = make_renderer(wall_house(), SimConfig(renderer="auto", width=8, height=8))
        second = make_renderer(wall_house(), SimConfig(renderer="auto", width=8, height=8))
    assert isinstance(first, NumpyRenderer) and isinstance(second, NumpyRenderer)
    fallback = [w for w in caught if "numpy ray caster" in str(w.message)]
    assert len(fallback) == 1 and "forced by the test" in str(fallback[0].message)
    # asking for GL explicitly does not fall back
    with pytest.raises(RendererUnavailableError, match="EGL"):
        make_renderer(wall_house(), SimConfig(renderer="gl"))


def test_context_failure_becomes_unavailable_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import moderngl

    from navmem.sim.render_gl import GLRenderer

    def broken(*args: object, **kwargs: object) -> None:
        raise Exception("eglGetDisplay failed")

    monkeypatch.setattr(moderngl, "create_standalone_context", broken)
    with pytest.raises(RendererUnavailableError, match="eglGetDisplay failed"):
        GLRenderer(wall_house(), SimConfig())


@pytest.mark.skipif(not HAS_GL, reason="no EGL context here")
def test_driver_setup_failure_becomes_unavailable_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import moderngl

    from navmem.sim.render_gl import GLRenderer

    def old_driver(self: object, *args: object) -> None:
        raise moderngl.Error("GLSL 3.30 is not supported")

    monkeypatch.setattr(GLRenderer, "_setup", old_driver)
    with pytest.raises(RendererUnavailableError, match="GLSL 3.30"):
        GLRenderer(wall_house(), SimConfig())


def test_bad_settings_are_named() -> None:
    with pytest.raises(NavmemError, match="'vulkan'"):
        make_renderer(wall_house(), SimConfig(renderer="vulkan"))
    with pytest.raises(NavmemError, match="hfov_deg"):
        make_renderer(wall_house(), SimConfig(renderer="numpy", hfov_deg=180.0))
    bad = _house([_obj(5, "box", [Box((0.0, 1.0, 0.0), (0.0, 1.0, 1.0), 0.0, (0.5, 0.5, 0.5))])])
    with pytest.raises(NavmemError, match="object 5"):
        make_renderer(bad, SimConfig(renderer="numpy"))


@pytest.mark.skipif(not HAS_GL, reason="no EGL context here")
def test_gl_render_after_close_fails() -> None:
    r = make_renderer(wall_house(), SimConfig(renderer="gl", width=8, height=8))
    r.close()
    r.close()  # idempotent
    with pytest.raises(RuntimeError, match="close"):
        r.render(AgentState((0.0, 0.0, 0.0), 0.0))


def test_bench_sim_measures_a_short_walk(house: House) -> None:
    """The benchmark's pieces run end to end on a small house and report sane fields."""
    from navmem.bench.sim_timings import RandomWalk, bench_distance_field, bench_follower, bench_renderer

    walk_a, walk_b = RandomWalk(np.random.default_rng(5)), RandomWalk(np.random.default_rng(5))
    seq = [walk_a.next(False) for _ in range(400)]
    assert seq == [walk_b.next(False) for _ in range(400)]
    assert 0.5 < seq.count(1) / len(seq) < 0.8  # mostly forward, some turns
    assert walk_a.next(True) in (2, 3)  # a collision makes it turn away
    rec = bench_renderer(house, "numpy", 16, steps=20, seed=1, repeats=1)
    assert rec["renderer"] == "numpy" and rec["resolution"] == 16 and rec["steps"] == 20
    assert rec["steps_per_s"] > 0 and rec["render_fps"] > 0 and 0.0 <= rec["collision_rate"] <= 1.0
    assert rec["rounds"] == 5  # at least five interleaved rounds whatever is asked
    assert rec["steps_per_s_min"] <= rec["steps_per_s"] <= rec["steps_per_s_max"]
    assert rec["step_over_render_min"] <= rec["step_over_render"] <= rec["step_over_render_max"]
    field = bench_distance_field(house, runs=2, seed=1)
    assert field["runs"] == 2 and field["ms_min"] <= field["ms_median"] <= field["ms_max"]
    follow = bench_follower(house, calls=10, seed=1)
    assert follow["calls"] == 10 and follow["goals"] >= 1


@pytest.mark.parametrize("name", RENDERERS)
def test_empty_house_sees_nothing(name: str) -> None:
    r = _make(name, _house([]), width=8, height=6, max_depth=7.5)
    rgb, depth, sem = r.render(AgentState((0.0, 0.0, 0.0), 1.0))
    r.close()
    assert np.all(sem == -1) and np.all(depth == np.float32(7.5)) and not rgb.any()


@pytest.mark.skipif(not HAS_GL, reason="no EGL context here")
def test_two_gl_renderers_keep_their_own_contexts() -> None:
    """Simulators may hold several renderers in one process: each draws its own house."""
    near, far = (make_renderer(wall_house(d), SimConfig(renderer="gl", width=16, height=16)) for d in (3.0, 5.0))
    state = AgentState((0.0, 0.0, 0.0), 0.0)
    assert near.device and near.device != "unknown"  # the GL_RENDERER string, for benchmark reports
    assert near.render(state)[1][8, 8] == pytest.approx(3.0, abs=1e-4)
    assert far.render(state)[1][8, 8] == pytest.approx(5.0, abs=1e-4)
    far.close()
    assert near.render(state)[1][8, 8] == pytest.approx(3.0, abs=1e-4)
    near.close()
