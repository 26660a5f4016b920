"""The feature cache: lookups equal the tower's own forward, other towers and damaged shards are refused by
name, an unfinished build resumes, kill -9 mid-build then the same build gives byte-identical files, and
runs of other frames under one root each get a cache or share a finished one of more frames."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from cache_builder import EPISODES, SHARD, build, frames_of, spec, tower

from navmem.errors import NavmemError
from navmem.policies.backbone import frames_to_tensor
from navmem.policies.feature_cache import MANIFEST, FeatureCache, FeatureSpec, build_feature_cache

BUILDER = Path(__file__).with_name("cache_builder.py")
FEW = [("ep03", [4, 1, 1, 7]), ("ep00", [0, 2]), ("ep07", [])]  # unsorted, repeated and empty on purpose


def _env() -> dict:
    src = str(Path(__file__).resolve().parents[2] / "src")
    return {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", ""), "OMP_NUM_THREADS": "1"}


def _files(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def _directory(root: Path, episodes=EPISODES) -> Path:
    """Where the cache of `episodes` goes: the spec's key, then 8 hex of sha256 over the sorted frame list."""
    order = sorted((e, sorted(set(f))) for e, f in episodes if f)
    text = json.dumps([[e, f] for e, f in order], separators=(",", ":"))
    return root / f"{spec().key()}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"


def _tower_on(keys) -> torch.Tensor:
    """The tower run on each frame alone: what the cache must give."""
    backbone = tower()
    with torch.no_grad():
        return torch.cat([backbone(frames_to_tensor(frames_of(e, [f]))) for e, f in keys])


def test_lookup_equals_the_tower_run_on_each_frame_alone(tmp_path: Path) -> None:
    cache = build(tmp_path, episodes=FEW)
    assert len(cache) == 5 and ("ep03", 7) in cache and ("ep03", 2) not in cache and ("ep07", 0) not in cache
    assert cache.directory == _directory(tmp_path, FEW)
    keys = [("ep03", 7), ("ep00", 0), ("ep03", 1), ("ep00", 2), ("ep03", 4), ("ep03", 7)]
    got = cache.lookup(keys)
    expected = _tower_on(keys)
    assert got.dtype == torch.float32 and got.shape == (6, 16, 2, 2)
    assert (got - expected).abs().max().item() < 1e-6
    assert got.abs().max().item() > 0.1  # features, not zeros
    # opened again from disk (a fresh object, fresh memory maps): the same values
    assert torch.equal(FeatureCache.open(tmp_path, spec()).lookup(keys), got)
    assert torch.equal(FeatureCache.open(tmp_path, spec(), FEW).lookup(keys), got)


def _counting():
    calls: list[int] = []

    def encode(frames):
        calls.append(len(frames))
        return torch.zeros(len(frames), 16, 2, 2)

    return calls, encode


def test_a_finished_cache_of_the_frames_or_more_is_opened_not_recomputed(tmp_path: Path) -> None:
    first = build(tmp_path, episodes=FEW)
    calls, encode = _counting()
    for subset in (FEW, [("ep00", [2])], [("ep03", [7, 1]), ("ep00", [0])]):
        again = build_feature_cache(tmp_path, spec(), subset, frames_of, encode, progress=False)
        assert again.directory == first.directory and len(again) == 5
        assert FeatureCache.open(tmp_path, spec(), subset).directory == first.directory
    assert calls == [] and [p.name for p in tmp_path.iterdir() if p.is_dir()] == [first.directory.name]
    keys = [("ep03", 1), ("ep00", 0)]
    assert torch.equal(again.lookup(keys), first.lookup(keys))


def test_other_frame_sets_under_one_root_each_get_a_cache_equal_to_the_tower(tmp_path: Path) -> None:
    few = build(tmp_path, episodes=FEW)
    other = [("ep00", [5, 0]), ("ep09", [3])]  # overlaps FEW, is no subset of it
    more = build(tmp_path, episodes=other)
    assert more.directory == _directory(tmp_path, other) != few.directory and len(more) == 3
    for cache, keys in ((few, [("ep03", 4), ("ep00", 2), ("ep00", 0)]),
                        (more, [("ep09", 3), ("ep00", 5), ("ep00", 0)])):
        assert (cache.lookup(keys) - _tower_on(keys)).abs().max().item() < 1e-6
    assert FeatureCache.open(tmp_path, spec(), other).directory == more.directory
    assert FeatureCache.open(tmp_path, spec(), [("ep00", [0])]).directory == more.directory  # the smaller holder
    # without frames, the one cache of the spec is ambiguous now: both are named
    with pytest.raises(NavmemError, match=f"2 feature caches of backbone {'a' * 64}.*{few.directory.name}.*"
                                          f"{more.directory.name}.*name the frames"):
        FeatureCache.open(tmp_path, spec())
    with pytest.raises(NavmemError, match=r"no feature cache of backbone a+ \(test/dinov3 patch grid\) holding these 2 "
                                          r"frames under .*build it first"):
        FeatureCache.open(tmp_path, spec(), [("ep00", [5, 6])])


def test_a_cache_written_before_frames_named_its_directory_is_still_shared(tmp_path: Path) -> None:
    first = build(tmp_path, episodes=FEW)
    first.directory.rename(tmp_path / spec().key())  # the older layout: root/<key>/
    calls, encode = _counting()
    cache = build_feature_cache(tmp_path, spec(), [("ep03", [4])], frames_of, encode, progress=False)
    assert calls == [] and cache.directory == tmp_path / spec().key()
    assert (cache.lookup([("ep03", 4)]) - _tower_on([("ep03", 4)])).abs().max().item() < 1e-6


def test_a_key_not_cached_is_named(tmp_path: Path) -> None:
    cache = build(tmp_path, episodes=FEW)
    with pytest.raises(NavmemError, match=r"no frame 3 of episode 'ep00'"):
        cache.lookup([("ep00", 0), ("ep00", 3)])
    with pytest.raises(NavmemError, match=r"no frame 0 of episode 'ep99'"):
        cache.lookup([("ep99", 0)])


def test_another_backbone_is_refused_naming_both_hashes(tmp_path: Path) -> None:
    cache = build(tmp_path, episodes=FEW)
    other = spec("b" * 64)
    with pytest.raises(NavmemError, match=f"no feature cache of backbone {'b' * 64}.*other backbones \\({'a' * 64}\\)"):
        FeatureCache.open(tmp_path, other)
    # the other tower's directory holding this tower's features (copied, renamed): refused by its manifest
    shutil.copytree(cache.directory, tmp_path / cache.directory.name.replace(spec().key(), other.key()))
    with pytest.raises(NavmemError, match=f"backbone sha256 {'a' * 64}, but this spec's backbone is {'b' * 64}"):
        FeatureCache.open(tmp_path, other)
    with pytest.raises(NavmemError, match=f"backbone sha256 {'a' * 64}"):
        build_feature_cache(tmp_path, other, FEW, frames_of, lambda f: None, progress=False)


def test_a_flipped_byte_is_refused_naming_the_shard(tmp_path: Path) -> None:
    victim = build(tmp_path).directory / "shard-00002.npy"
    data = bytearray(victim.read_bytes())
    data[-5] ^= 0x01
    victim.write_bytes(bytes(data))
    cache = FeatureCache.open(tmp_path, spec())  # sizes agree: found when the shard is first used
    assert cache.lookup([("ep00", 0)]).shape == (1, 16, 2, 2)  # shard 0 is sound
    with pytest.raises(NavmemError, match=r"shard-00002\.npy is damaged.*delete the directory to rebuild"):
        cache.lookup([("ep00", 1), (EPISODES[4][0], 10)])  # row 130: shard 2


def test_a_truncated_shard_is_refused_at_open(tmp_path: Path) -> None:
    victim = build(tmp_path).directory / "shard-00001.npy"
    victim.write_bytes(victim.read_bytes()[:-100])
    with pytest.raises(NavmemError, match=r"shard-00001\.npy: \d+ bytes, the manifest says \d+ \(truncated"):
        FeatureCache.open(tmp_path, spec())


def test_an_unfinished_cache_is_refused_by_open_and_resumed_by_build(tmp_path: Path) -> None:
    whole = build(tmp_path / "whole")
    cut = build(tmp_path / "cut").directory
    (cut / MANIFEST).unlink()
    for name in ("shard-00002.npy", "shard-00004.npy"):
        (cut / name).unlink()
    with pytest.raises(NavmemError, match=r"unfinished \(no manifest\.json\)"):
        FeatureCache.open(tmp_path / "cut", spec())
    with pytest.raises(NavmemError, match=r"unfinished \(no manifest\.json\)"):
        FeatureCache.open(tmp_path / "cut", spec(), EPISODES)
    kept = (cut / "shard-00000.npy").stat().st_ino
    messages: list[str] = []
    build(tmp_path / "cut", log=messages.append)
    assert any("3 of 5 shards already written" in m for m in messages)
    assert (cut / "shard-00000.npy").stat().st_ino == kept  # not rewritten
    assert _files(cut) == _files(whole.directory)


def test_kill_9_during_building_then_the_same_build_is_byte_identical(tmp_path: Path) -> None:
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    subprocess.run([sys.executable, str(BUILDER), str(whole)], env=_env(), check=True, timeout=300)
    directory = _directory(killed)
    proc = subprocess.Popen([sys.executable, str(BUILDER), str(killed), "0.05"], env=_env())
    try:
        deadline = time.monotonic() + 240
        while not (directory / "shard-00000.npy").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the build ended before its first shard"
            time.sleep(0.005)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert not (directory / MANIFEST).exists() and not (directory / "shard-00004.npy").exists()
    subprocess.run([sys.executable, str(BUILDER), str(killed)], env=_env(), check=True, timeout=300)
    reference = _files(_directory(whole))
    assert sorted(reference) == ["manifest.json", "plan.json"] + [f"shard-{k:05d}.npy" for k in range(5)]
    assert _files(directory) == reference
    manifest = json.loads(reference["manifest.json"])
    assert manifest["frames"] == 300 and [s["rows"] for s in manifest["shards"]] == [SHARD] * 4 + [300 - 4 * SHARD]


def test_bad_encoder_output_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    with pytest.raises(NavmemError, match=r"encode gave features of shape \(5, 16, 2\), the spec says \(5, 16, 2, 2\)"):
        build_feature_cache(tmp_path, spec(), FEW, frames_of, lambda f: torch.zeros(len(f), 16, 2), progress=False)
    with pytest.raises(NavmemError, match=r"gave uint8 \(2, 8, 8, 3\), expected uint8 \(2, 32, 32, 3\)"):
        build_feature_cache(tmp_path, spec(), FEW, lambda e, f: np.zeros((len(f), 8, 8, 3), np.uint8),
                            lambda f: torch.zeros(len(f), 16, 2, 2), progress=False)
    assert not list(tmp_path.glob("*/*.npy"))


def test_the_key_names_the_spec() -> None:
    base = FeatureSpec("a" * 64, "x", (32, 32), (16, 2, 2))
    assert base.key() == FeatureSpec("a" * 64, "x", [32, 32], [16, 2, 2]).key() and len(base.key()) == 16
    others = {FeatureSpec("b" * 64, "x", (32, 32), (16, 2, 2)).key(), FeatureSpec("a" * 64, "y", (32, 32), (16, 2, 2)).key(),
              FeatureSpec("a" * 64, "x", (32, 16), (16, 2, 2)).key(), FeatureSpec("a" * 64, "x", (32, 32), (16, 4)).key()}
    assert base.key() not in others and len(others) == 4
