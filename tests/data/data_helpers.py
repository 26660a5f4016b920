"""Helpers shared by the data-pipeline tests: start views, step rows, the module simulator, shard damage."""

from __future__ import annotations

import numpy as np
import pytest

from pathlib import Path

from navmem.data.pipelines.enrich import View
from navmem.data.store.dataset import open_dataset
from navmem.data.pipelines.moveto import MoveToConfig, sample_house
from navmem.scene.house import scene_id_for_seed
from navmem.sim.base import AgentState, SimConfig, quaternion_to_heading
from navmem.sim.embedded import EmbeddedSimulator


def start_views(house_seeds, per_house: int, seed: int, size: int) -> list[View]:
    """Single-segment move-to episodes of each house, as views of their first frames."""
    sim = EmbeddedSimulator(SimConfig(width=size, height=size))
    out = []
    try:
        for hs in house_seeds:
            episodes, _, _ = sample_house(sim, scene_id_for_seed(hs), per_house, 1, seed, MoveToConfig(size=size))
            for e in episodes:
                st = AgentState(e.start_position, quaternion_to_heading(e.start_rotation))
                obs = sim.set_state(st)
                out.append(View(e.episode_id, 0, e.instruction, int(e.goals[0].object_id), sim.scene_graph(), st,
                                obs.rgb.copy(), obs.semantic.copy()))
    finally:
        sim.close()
    return out


def episode_steps(shard, episode_id: str) -> list[dict]:
    """The episode's step rows in step order."""
    return sorted((s for s in shard.steps if s["episode_id"] == episode_id), key=lambda s: s["step_index"])


def step_pose(step: dict) -> AgentState:
    """The agent state a step row records."""
    return AgentState((step["x"], step["y"], step["z"]), step["heading"])


def visible_objects(sim, step: dict, min_px: int) -> set[int]:
    """Instance ids covering at least `min_px` pixels of the semantic frame seen from a step row's pose."""
    sem = sim.set_state(step_pose(step)).semantic
    ids, counts = np.unique(sem[sem >= 0], return_counts=True)
    return {int(i) for i, c in zip(ids, counts) if c >= min_px}


def module_sim(config: SimConfig):
    """A module-scoped `sim` fixture: one embedded simulator per test module, houses loaded in turn.

    Use as ``sim = module_sim(SimConfig(width=SIZE, height=SIZE))`` at a test module's top level.
    """

    @pytest.fixture(scope="module")
    def sim():
        s = EmbeddedSimulator(config)
        yield s
        s.close()

    return sim


SHARD_DAMAGE = ("deleted", "emptied", "altered", "record-deleted", "record-garbled")


def damage_shard(folder, damage: str) -> str:
    """Damage one written shard folder the way `damage` names (see SHARD_DAMAGE); the file it hit."""
    import pyarrow.parquet as pq

    target = folder / "samples.parquet"
    if damage == "deleted":
        target.unlink()
    elif damage == "emptied":
        target.write_bytes(b"")
    elif damage == "altered":
        # a valid parquet file with the right name but other rows: only the hash tells
        pq.write_table(pq.read_table(target).slice(0, 1), target)
    elif damage == "record-deleted":
        (folder / "shard.json").unlink()
    elif damage == "record-garbled":
        (folder / "shard.json").write_text("{not json")
    else:
        raise ValueError(f"unknown damage {damage!r}")
    return "shard.json" if damage.startswith("record") else "samples.parquet"


def scenes(*seeds: int) -> list[str]:
    """Scene ids of house seeds."""
    return [scene_id_for_seed(s) for s in seeds]


def dataset_fingerprint(root: Path) -> dict:
    """Everything that must match between two runs: tables, manifest, and every frame's bytes."""
    ds = open_dataset(root)
    out = {"info": ds.info, "episodes": ds.episodes.to_pylist(), "samples": ds.samples.to_pylist(),
           "steps": ds.steps.to_pylist()}
    import pyarrow.parquet as pq

    out["frames"] = [pq.read_table(p).to_pylist() for p in ds.shard_files("frames")]
    return out


def run_generation(cmd: list[str], out: Path, kill_after_shards: int | None = None, cwd: Path | None = None) -> None:
    """Run a generation command to the end, or SIGKILL it (the driver only: its workers must die with
    it) once `kill_after_shards` shards of `out` are finished."""
    import os
    import signal
    import subprocess
    import time

    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if kill_after_shards is None:
        _, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err.decode()
        return
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list((out / "data").glob("shard-*"))) >= kill_after_shards:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
