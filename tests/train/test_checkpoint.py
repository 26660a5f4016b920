"""Checkpoint files: atomic sealing, `latest`, pruning, verification, RNG states."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from navmem.errors import NavmemError
from navmem.train import checkpoint as ckpt

WEIGHTS = "pretrained_model/model.safetensors"


def _seal(root, step, keep=2, payload=b"weights"):
    tmp = ckpt.make_temp(root, step)
    (tmp / WEIGHTS).write_bytes(payload * step)
    return ckpt.finish(root, tmp, {"step": step, "policy": "p"}, keep)


def test_finish_renames_points_latest_and_prunes(tmp_path):
    root = tmp_path / "checkpoints"
    for step in (2, 4, 6):
        _seal(root, step)
    assert ckpt.checkpoint_steps(root) == [4, 6]
    assert (root / "latest").is_symlink() and ckpt.latest(root) == (root / "00000006").resolve()
    info = ckpt.read_checkpoint(root / "latest")
    assert info.step == 6 and info.manifest["files"][WEIGHTS]["bytes"] == 6 * len(b"weights")
    assert not list(root.glob(".*"))  # no temporary left


def test_stale_temporaries_are_removed(tmp_path):
    root = tmp_path / "checkpoints"
    _seal(root, 1)
    half = ckpt.temp_dir(root, 2)
    half.mkdir()
    (half / "model.safetensors").write_bytes(b"half")
    (root / ".latest.tmp123").symlink_to("00000002")
    removed = ckpt.remove_stale(root)
    assert {p.name for p in removed} == {".tmp-00000002", ".latest.tmp123"}
    assert ckpt.checkpoint_steps(root) == [1] and ckpt.latest(root).name == "00000001"


@pytest.mark.parametrize("damage, words", [
    ("truncate", [WEIGHTS, "truncated"]),
    ("flip", [WEIGHTS, "corrupt"]),
    ("delete", [WEIGHTS, "missing"]),
    ("manifest", ["training_state/checkpoint.json", "not a complete navmem checkpoint"]),
])
def test_damaged_checkpoints_are_refused_by_name(tmp_path, damage, words):
    root = tmp_path / "checkpoints"
    path = _seal(root, 3)
    weights = path / WEIGHTS
    if damage == "truncate":
        weights.write_bytes(weights.read_bytes()[:-5])
    elif damage == "flip":
        data = bytearray(weights.read_bytes())
        data[0] ^= 0xFF
        weights.write_bytes(bytes(data))
    elif damage == "delete":
        weights.unlink()
    else:
        (path / "training_state" / "checkpoint.json").unlink()
    with pytest.raises(NavmemError) as err:
        ckpt.read_checkpoint(root / "latest")
    for w in words:
        assert w in str(err.value)


def test_rng_states_round_trip_through_json(tmp_path):
    import json

    random.seed(1), np.random.seed(2), torch.manual_seed(3)
    state = json.loads(json.dumps(ckpt.rng_state()))
    expected = (random.random(), np.random.rand(), torch.rand(3))
    random.seed(9), np.random.seed(9), torch.manual_seed(9)
    ckpt.set_rng_state(state)
    got = (random.random(), np.random.rand(), torch.rand(3))
    assert got[0] == expected[0] and got[1] == expected[1] and torch.equal(got[2], expected[2])


def test_torch_state_files_load_without_pickle(tmp_path):
    path = tmp_path / "optimizer.pt"
    ckpt.torch_save_atomic(path, {"state": {0: {"exp_avg": torch.ones(2)}}, "param_groups": [{"lr": 0.1}]})
    assert torch.equal(ckpt.torch_load_safe(path)["state"][0]["exp_avg"], torch.ones(2))
    path.write_bytes(b"not a torch file")
    with pytest.raises(NavmemError, match="optimizer.pt: not a readable torch state file"):
        ckpt.torch_load_safe(path)
