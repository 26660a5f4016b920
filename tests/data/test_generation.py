"""Sharded generation: determinism, resume after SIGKILL, worker processes, job checks, the CLI.

`generate_shard` below is a small real pipeline (the follower walks between random navigable points
of a generated house, every visited pose rendered), so the driver is tested independently of the
vlmb/frontier/lifelong pipelines.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from data_helpers import damage_shard, dataset_fingerprint, run_generation, scenes

from navmem.data.generation import GenerationSummary, generate_dataset
from navmem.data.pipelines import PIPELINES, PipelineSpec, resolve_pipeline
from navmem.data.store.shard import Shard
from navmem.data.store.dataset import open_dataset
from navmem.data.store.layout import shard_dir
from navmem.errors import NavmemError
from navmem.scene.house import seed_from_scene_id
from navmem.sim.base import AgentState
from navmem.sim.follower import ShortestPathFollower

HERE = Path(__file__).resolve().parent


REPO = HERE.parent.parent


@dataclass(frozen=True)
class WalkConfig:
    """The test pipeline's settings."""

    seed: int = 0
    episodes: int = 3
    max_steps: int = 8
    size: int = 32
    min_distance: float = 1.0


def generate_shard(scene_id: str, config: WalkConfig, sim) -> Shard:
    """Walk the follower towards random points; one sample per step (memory = frames so far)."""
    if config.episodes < 1:
        raise NavmemError(f"episodes must be >= 1, got {config.episodes}")
    house_seed = seed_from_scene_id(scene_id)
    rng = np.random.default_rng([config.seed, house_seed])
    follower = ShortestPathFollower(sim)  # the protocol is all this pipeline uses
    shard = Shard(scene_id=scene_id, rejected=Counter())
    for k in range(config.episodes):
        start, goal = sim.sample_navigable(rng), sim.sample_navigable(rng)
        heading = float(rng.uniform(-math.pi, math.pi))
        d = sim.geodesic_distance(start, goal)
        if not math.isfinite(d):
            shard.rejected["unreachable goal"] += 1
            continue
        if d < config.min_distance:
            shard.rejected["goal too close"] += 1
            continue
        actions, states = follower.rollout(AgentState(start, heading), goal, 0.5, config.max_steps)
        eid = f"walk-{house_seed:05d}-{k:03d}"
        frames = np.stack([sim.set_state(s).rgb for s in states[:-1]])
        shard.frames[eid] = frames
        instruction = f"walk to {goal[0]:.2f}, {goal[2]:.2f}"
        shard.episodes.append(dict(
            episode_id=eid, scene_id=scene_id, split="train",
            pipeline="vlmb", instruction=instruction, num_steps=len(actions),
            info_json=json.dumps({"geodesic": d}),
        ))
        for t, (a, s) in enumerate(zip(actions, states)):
            shard.steps.append(dict(
                episode_id=eid, step_index=t, x=s.position[0], y=s.position[1], z=s.position[2],
                heading=s.heading, action=int(a), frame_index=t,
            ))
            shard.samples.append(dict(
                sample_id=f"{eid}-{t:03d}", episode_id=eid, pipeline="vlmb", instruction=instruction,
                goal_kind="moveto", goal_category="point", answer=f"<coordinate>{goal[0]:.2f}, {goal[2]:.2f}</coordinate>",
                answer_kind="target", answer_x=float(goal[0]), answer_y=float(goal[2]),
                memory_frames=list(range(t + 1)), target_action=int(a), goal_image_frame=-1,
                extra_json="{}",
            ))
    return shard


WALK = PipelineSpec("walk", generate_shard, WalkConfig)


@dataclass(frozen=True)
class OuterConfig:
    """A config with a nested one, for the CLI's option builder."""

    seed: int = 0
    walk: WalkConfig = WalkConfig()
    tags: tuple[str, ...] = ()
    fast: bool = False


@dataclass(frozen=True)
class WalkConfigNoSeed:
    """A config without a seed field."""

    episodes: int = 1


def test_generate_in_process_writes_a_readable_dataset(tmp_path: Path) -> None:
    summary = generate_dataset(WALK, scenes(0, 1), WalkConfig(), tmp_path / "ds", workers=1, progress=False)
    assert isinstance(summary, GenerationSummary)
    ds = open_dataset(tmp_path / "ds")
    assert summary.samples == ds.samples.num_rows == ds.info["counts"]["samples"] > 0
    assert summary.samples_generated == summary.samples and summary.scenes_generated == 2
    assert summary.episodes + sum(summary.rejected.values()) == 2 * WalkConfig().episodes
    assert summary.samples_per_minute > 0 and summary.dataset_bytes > 0
    assert "samples/min" in summary.format()
    # Frames are the simulator's renders, pixel for pixel (PNG is lossless): re-render one step.
    from navmem.sim.base import SimConfig
    from navmem.sim.embedded import embedded_factory

    sim = embedded_factory(SimConfig(width=32, height=32))()
    sim.load_scene("house_00001")
    steps = [r for r in ds.steps.to_pylist() if r["episode_id"].startswith("walk-00001")]
    row = steps[-1]
    obs = sim.set_state(AgentState((row["x"], row["y"], row["z"]), row["heading"]))
    np.testing.assert_array_equal(ds.frame(row["episode_id"], row["frame_index"]), obs.rgb)
    sim.close()
    # A second run over a complete dataset generates nothing and leaves it unchanged.
    before = dataset_fingerprint(tmp_path / "ds")
    again = generate_dataset(WALK, scenes(0, 1), WalkConfig(), tmp_path / "ds", workers=1, progress=False)
    assert again.scenes_generated == 0 and again.scenes_resumed == 2 and again.samples == summary.samples
    assert dataset_fingerprint(tmp_path / "ds") == before


def test_workers_match_in_process_and_half_written_shards_are_redone(tmp_path: Path) -> None:
    generate_dataset(WALK, scenes(2, 3, 4), WalkConfig(), tmp_path / "one", workers=1, progress=False)
    # A killed run's leftovers: a half-written temporary shard and a missing shard (house 3).
    generate_dataset(WALK, scenes(2, 3, 4), WalkConfig(), tmp_path / "two", workers=1, progress=False)
    two = tmp_path / "two"
    (two / "meta" / "info.json").unlink()
    import shutil

    shutil.move(shard_dir(two, "house_00003"), two / "data" / ".tmp-shard-house_00003.999")
    (two / "data" / ".tmp-shard-house_00003.999" / "samples.parquet").write_bytes(b"half")
    with pytest.raises(NavmemError, match="info.json"):
        open_dataset(two)
    summary = generate_dataset(WALK, scenes(2, 3, 4), WalkConfig(), two, workers=2, progress=False)
    assert summary.scenes_generated == 1 and summary.scenes_resumed == 2
    assert not list((two / "data").glob(".tmp-*"))
    assert dataset_fingerprint(two) == dataset_fingerprint(tmp_path / "one")


def test_a_different_job_in_the_same_directory_is_refused(tmp_path: Path) -> None:
    generate_dataset(WALK, scenes(0), WalkConfig(), tmp_path, workers=1, progress=False)
    with pytest.raises(NavmemError, match="generation.json.*differs in config"):
        generate_dataset(WALK, scenes(0), WalkConfig(seed=1), tmp_path, workers=1, progress=False)
    with pytest.raises(NavmemError, match="scene_ids"):
        generate_dataset(WALK, scenes(0, 1), WalkConfig(), tmp_path, workers=1, progress=False)
    # A job that failed before finishing any shard (a bad option) may be replaced by a corrected one.
    fresh = tmp_path / "fresh"
    with pytest.raises(NavmemError, match="pipeline walk, scene house_00000: episodes must be >= 1"):
        generate_dataset(WALK, scenes(0), WalkConfig(episodes=0), fresh, workers=1, progress=False)
    assert not list((fresh / "data").glob("*"))
    assert generate_dataset(WALK, scenes(0), WalkConfig(), fresh, workers=1, progress=False).scenes_generated == 1


def test_built_in_pipelines_record_their_config_types_by_the_names_their_datasets_always_had() -> None:
    # The names are part of meta/generation.json and meta/info.json: a dataset begun before a config
    # class moved must resume, and a new dataset's manifest must not change with the code's layout.
    recorded = {name: build().config_name for name, build in PIPELINES.items()}
    assert recorded == {"vlmb": "navmem.data.vlmb.VlmbConfig", "frontier": "navmem.data.frontier.FrontierConfig",
                        "lifelong": "navmem.data.lifelong.LifelongConfig", "bc": "navmem.data.imitation.BcConfig",
                        "vision": "navmem.data.pipelines.vision.VisionConfig"}
    assert WALK.config_name == f"{WalkConfig.__module__}.WalkConfig"  # a pipeline of one's own: its module path


def test_bad_arguments() -> None:
    with pytest.raises(NavmemError, match="unknown pipeline 'nope'"):
        resolve_pipeline("nope")
    with pytest.raises(NavmemError, match="WalkConfig"):
        generate_dataset(WALK, scenes(0), object(), "/tmp/never", progress=False)
    with pytest.raises(NavmemError, match="distinct"):
        generate_dataset(WALK, scenes(1, 1), WalkConfig(), "/tmp/never", progress=False)


_DRIVER = """
import sys
sys.path.insert(0, {here!r})
from test_generation import WALK, WalkConfig
from navmem.data.generation import generate_dataset
generate_dataset(WALK, ["house_%05d" % s for s in range(5, 9)], WalkConfig(episodes=3, max_steps=10), sys.argv[1],
                 workers=2, progress=False)
"""


def _run_driver(out: Path, kill_after_shards: int | None) -> None:
    run_generation([sys.executable, "-c", _DRIVER.format(here=str(HERE)), str(out)], out, kill_after_shards, REPO)


def test_sigkill_then_rerun_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    _run_driver(tmp_path / "whole", None)
    killed = tmp_path / "killed"
    _run_driver(killed, kill_after_shards=1)
    assert not (killed / "meta" / "info.json").exists()
    finished_at_kill = {p.name for p in (killed / "data").glob("shard-*")}
    assert 1 <= len(finished_at_kill) < 4
    time.sleep(0.5)  # an orphaned worker would finish and rename its shard in this time
    _run_driver(killed, None)
    assert dataset_fingerprint(killed) == dataset_fingerprint(tmp_path / "whole")


def test_cli_generate_parses_houses_and_options() -> None:
    import argparse

    from navmem.cli import generate as cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    with pytest.raises(NavmemError, match="--houses"):
        cli.parse_houses("3:x")
    assert cli.parse_houses("2:5") == ["house_00002", "house_00003", "house_00004"]
    with pytest.raises(NavmemError, match="more than"):
        cli.parse_houses("0:999999999")
    spec_options = cli.config_options(WalkConfig)
    assert {"episodes", "max_steps", "size", "min_distance"} <= {o.dest for o in spec_options}
    config = cli.build_config(WalkConfig, {"episodes": 5, "min_distance": 2.5}, seed=7)
    assert config == WalkConfig(seed=7, episodes=5, min_distance=2.5)
    # One level of nesting: the fields of a dataclass field become --field-sub options.
    nested = cli.config_options(OuterConfig)
    assert {o.flag for o in nested} == {"--walk-episodes", "--walk-max-steps", "--walk-size",
                                        "--walk-min-distance", "--walk-seed", "--tags", "--fast"}
    built = cli.build_config(OuterConfig, {"walk__episodes": 2, "tags": ["a", "b"], "fast": True}, seed=3)
    assert built == OuterConfig(seed=3, walk=WalkConfig(episodes=2), tags=("a", "b"), fast=True)
    with pytest.raises(NavmemError, match="no seed field"):
        cli.build_config(WalkConfigNoSeed, {}, seed=1)


def test_sim_config_of_reads_the_pipeline_configs() -> None:
    from navmem.data.generation import sim_config_of
    from navmem.sim.base import SimConfig

    assert sim_config_of(WalkConfig(size=48)) == SimConfig(width=48, height=48)
    assert sim_config_of(OuterConfig()) == SimConfig()

    @dataclass(frozen=True)
    class WithMethod:
        frame_size: int = 40

        def sim_config(self) -> SimConfig:
            return SimConfig(width=self.frame_size, height=self.frame_size, hfov_deg=79.0)

    assert sim_config_of(WithMethod()) == SimConfig(width=40, height=40, hfov_deg=79.0)


@pytest.fixture(scope="module")
def finished_walk(tmp_path_factory) -> tuple[Path, dict]:
    """A finished two-scene walk dataset and its fingerprint."""
    root = tmp_path_factory.mktemp("walk") / "ds"
    generate_dataset(WALK, scenes(0, 1), WalkConfig(), root, workers=1, progress=False)
    return root, dataset_fingerprint(root)


@pytest.mark.parametrize("damage", ["deleted", "emptied", "altered", "record-deleted"])
def test_a_damaged_shard_is_rebuilt_not_resumed(finished_walk, tmp_path: Path, damage: str) -> None:
    import shutil

    source, fingerprint = finished_walk
    root = tmp_path / "ds"
    shutil.copytree(source, root)
    named = damage_shard(shard_dir(root, "house_00001"), damage)
    messages: list[str] = []
    summary = generate_dataset(WALK, scenes(0, 1), WalkConfig(), root, workers=1, progress=False,
                               log=messages.append)
    assert summary.scenes_resumed == 1 and summary.scenes_generated == 1
    assert summary.scenes_rebuilt == 1 and "1 of them rebuilt after damage" in summary.format()
    assert len(messages) == 1 and "house_00001" in messages[0] and named in messages[0]
    assert dataset_fingerprint(root) == fingerprint


def test_a_config_with_nan_is_refused_before_any_file_exists(tmp_path: Path) -> None:
    with pytest.raises(NavmemError, match=r"the generation job.config.min_distance: nan is not a finite number"):
        generate_dataset(WALK, scenes(0), WalkConfig(min_distance=float("nan")), tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("bad, message", [
    (["house_00001", "house_00001"], "must be distinct"),
    ([], "no scenes"),
    (["../escape"], "cannot name a shard"),
], ids=["repeat", "none", "path"])
def test_bad_scene_lists_are_refused_before_any_file_exists(tmp_path: Path, bad: list[str], message: str) -> None:
    with pytest.raises(NavmemError, match=message):
        generate_dataset(WALK, bad, WalkConfig(), tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()


_FULL_DISK_DRIVER = """
import resource, signal, sys
sys.path.insert(0, {here!r})
from test_generation import WALK, WalkConfig
from navmem.data.generation import generate_dataset
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG, as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (6000, 6000))
try:
    generate_dataset(WALK, ["house_00000"], WalkConfig(), sys.argv[1], progress=False)
except OSError as exc:  # the CLI reports it in one line
    print(exc.strerror)
"""


def test_a_full_disk_leaves_no_half_shard_and_a_rerun_finishes(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    proc = subprocess.run([sys.executable, "-c", _FULL_DISK_DRIVER.format(here=str(HERE)), str(out)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "File too large"
    leftovers = [p.name for p in (out / "data").iterdir()] if (out / "data").exists() else []
    assert leftovers == [] and not (out / "meta" / "info.json").exists()
    summary = generate_dataset(WALK, scenes(0), WalkConfig(), out, progress=False)
    assert summary.scenes_generated == 1 and open_dataset(out).samples.num_rows == summary.samples
