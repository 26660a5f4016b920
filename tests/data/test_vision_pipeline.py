"""The vision pipeline and its loader: labels as rendered, split refusal, kill -9 resume, HF datasets, batches."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from data_helpers import run_generation

from navmem.data.generation import generate_dataset
from navmem.data.loaders.vision import VisionBatches, VisionFrames, collate_views
from navmem.data.pipelines.vision import VisionConfig, parse_sizes
from navmem.data.pipelines.vision_frames import render_views
from navmem.data.store.dataset import open_dataset
from navmem.errors import NavmemError
from navmem.scene.house import scene_id_for_seed

NAVMEM = str(Path(sys.executable).with_name("navmem"))
SIZES = "32,40x48"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Houses 2-4 (house 4 is val_unseen), 5 views each at 32x32 and 40x48."""
    out = tmp_path_factory.mktemp("vision") / "ds"
    generate_dataset("vision", [scene_id_for_seed(s) for s in (2, 3, 4)],
                     VisionConfig(sizes=SIZES, views_per_house=5, seed=3), out, progress=False)
    return out


def test_frames_and_labels_are_the_rendered_views(dataset: Path) -> None:
    ds = open_dataset(dataset)
    assert ds.info["counts"] == {"scenes": 3, "episodes": 4, "steps": 20, "samples": 20, "frames": 20}
    assert ds.info["rejected"] == {"val_unseen house": 1}
    assert ds.info["labels"]["rows"] == 20 and ds.info["frames"]["sizes_hw"] == [[32, 32], [40, 48]]
    for size in parse_sizes(SIZES):
        views = render_views(3, 5, size, seed=3)
        eid = f"house_00003/vision/{size[0]}x{size[1]}"
        rgb = ds.frames(eid, range(5))
        category, depth = ds.labels(eid, range(5))
        assert np.array_equal(rgb, np.stack([v.rgb for v in views]))
        assert np.array_equal(category, np.stack([v.category for v in views]))
        assert np.abs(depth - np.stack([v.depth for v in views])).max() <= 0.0005 + 1e-6
        steps = [s for s in ds.steps.to_pylist() if s["episode_id"] == eid]
        assert [(s["x"], s["y"], s["z"], s["heading"]) for s in steps] == [(*v.position, v.heading) for v in views]
    assert not any("house_00004" in e for e in ds.episodes.column("episode_id").to_pylist())


def test_the_probe_split_renders_only_val_unseen_houses(tmp_path: Path) -> None:
    out = tmp_path / "probe"
    generate_dataset("vision", [scene_id_for_seed(s) for s in (3, 4)],
                     VisionConfig(sizes="32", views_per_house=2, split="val_unseen"), out, progress=False)
    ds = open_dataset(out)
    assert ds.episodes.column("scene_id").to_pylist() == ["house_00004"]
    assert ds.info["rejected"] == {"train house": 1}
    assert len(VisionFrames(out, splits=["val_unseen"])) == 2


def test_hf_datasets_reads_frames_and_labels(dataset: Path) -> None:
    datasets = pytest.importorskip("datasets")
    labels = datasets.load_dataset(str(dataset), "labels", split="train")
    assert len(labels) == 20
    row = labels[0]
    assert row["category_png"].mode == "L" and row["depth_png"].mode.startswith("I")
    frames = datasets.load_dataset(str(dataset), "frames", split="train")
    assert len(frames) == 20 and frames[0]["png"].mode == "RGB"


def test_loader_batches_at_one_size(dataset: Path) -> None:
    frames = VisionFrames(dataset, (40, 48))
    assert len(frames) == 10
    batch = next(iter(VisionBatches(frames, 4, seed=0)))
    assert batch["rgb"].shape == (4, 40, 48, 3) and str(batch["rgb"].dtype) == "torch.uint8"
    assert batch["category"].shape == (4, 40, 48) and str(batch["category"].dtype) == "torch.int64"
    assert batch["depth"].shape == (4, 40, 48) and str(batch["depth"].dtype) == "torch.float32"
    one = frames[int(batch["index"][0])]
    assert (one["rgb"] == batch["rgb"][0]).all() and (one["category"] == batch["category"][0]).all()
    floats = VisionFrames(dataset, (40, 48), rgb_float=True)[0]["rgb"]
    assert str(floats.dtype) == "torch.float32" and float(floats.max()) <= 1.0
    assert collate_views([frames[0], frames[1]])["index"].tolist() == [0, 1]
    with pytest.raises(NavmemError, match="size must be given, the dataset holds 32x32, 40x48"):
        VisionFrames(dataset)
    with pytest.raises(NavmemError, match="size 64x64"):
        VisionFrames(dataset, 64)


def test_seeded_shuffling_resumes_where_it_stopped(dataset: Path) -> None:
    frames = VisionFrames(dataset, 32)

    def indices(stream: VisionBatches, n: int) -> list[list[int]]:
        it = iter(stream)
        return [next(it)["index"].tolist() for _ in range(n)]

    whole = indices(VisionBatches(frames, 3, seed=5), 7)  # 3 batches an epoch: crosses two epochs
    assert whole == indices(VisionBatches(frames, 3, seed=5), 7)
    assert whole != indices(VisionBatches(frames, 3, seed=6), 7)
    first = VisionBatches(frames, 3, seed=5)
    head = indices(first, 4)
    state = first.state_dict()
    assert state["epoch"] == 1 and state["offset"] == 1
    rest = VisionBatches(frames, 3, seed=5)
    rest.load_state_dict(state)
    assert head + indices(rest, 3) == whole
    with pytest.raises(NavmemError, match="batch_size=3, this stream has 2"):
        VisionBatches(frames, 2, seed=5).load_state_dict(state)
    with pytest.raises(NavmemError, match="batch_size 11 is more than the 10 frames"):
        VisionBatches(frames, 11)


@pytest.mark.parametrize("sizes, message", [("0", "each side must lie"), ("48,48", "given twice"),
                                            ("48x", "not a size"), ("", "expected sizes"), ("4x5x6", "not a size")])
def test_bad_sizes_are_refused_by_name(sizes: str, message: str) -> None:
    with pytest.raises(NavmemError, match=f"sizes .*{message}"):
        VisionConfig(sizes=sizes)
    with pytest.raises(NavmemError, match="split 'test'"):
        VisionConfig(split="test")


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != ".lock"}


def _generate(out: Path, kill_after_shards: int | None = None) -> None:
    cmd = [NAVMEM, "generate", "vision", "--houses", "0:7", "--sizes", SIZES, "--views-per-house", "24",
           "--workers", "2", "--quiet", "--out", str(out)]
    run_generation(cmd, out, kill_after_shards)


def test_kill_9_then_the_same_command_gives_identical_bytes(tmp_path: Path) -> None:
    _generate(tmp_path / "whole")
    killed = tmp_path / "killed"
    _generate(killed, kill_after_shards=1)
    assert not (killed / "meta" / "info.json").exists()
    time.sleep(0.5)
    _generate(killed)
    assert _tree(killed) == _tree(tmp_path / "whole")
    assert any(name.endswith("labels.parquet") for name in _tree(killed))


def test_the_cli_refuses_a_bad_size_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([NAVMEM, "generate", "vision", "--houses", "0:2", "--sizes", "48,3", "--out",
                           str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "sizes '48,3': size 3x3: each side must lie in 8..2048 pixels" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_depth_is_stored_in_whole_millimetres() -> None:
    from navmem.data.store.labels import depth_to_mm, mm_to_depth

    metres = np.array([np.nan, -1.0, 0.0004, 0.0006, 1.25, 10.0, 70.0, np.inf], np.float32)
    assert depth_to_mm(metres).tolist() == [0, 0, 0, 1, 1250, 10000, 65535, 65535]
    assert mm_to_depth(np.array([1250], np.uint16)).tolist() == [1.25]
