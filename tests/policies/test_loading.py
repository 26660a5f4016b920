"""One loader for every saved policy: a run, its `latest` or step checkpoint, a bare saved policy; no training code."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from navmem.errors import NavmemError
from navmem.policies.loading import load_policy, saved_policy_dir, shared_policy
from navmem.policies.pretrained import save_pretrained

# a toy run written by `navmem train` in the flat layout of earlier versions (tests/train/fixtures)
OLD_RUN = Path(__file__).resolve().parents[1] / "train" / "fixtures" / "old_run"


@pytest.fixture()
def run(tmp_path) -> Path:
    """The fixture run, converted to today's layout."""
    from navmem.train.upgrade import upgrade_run

    copy = tmp_path / "run"
    shutil.copytree(OLD_RUN, copy, symlinks=True)
    assert upgrade_run(copy) == [2]
    return copy


def _weights(policy: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {n: p.detach() for n, p in policy.named_parameters()}


def test_run_latest_step_and_bare_directory_load_the_same_policy(run, tmp_path):
    saved = load_file(str(run / "checkpoints" / "00000002" / "pretrained_model" / "model.safetensors"))
    bare = tmp_path / "elsewhere"
    shutil.copytree(run / "checkpoints" / "00000002" / "pretrained_model", bare)
    for form in (run, run / "checkpoints" / "latest", run / "checkpoints" / "00000002", bare):
        policy = load_policy(form)
        assert type(policy).__name__ == "ToyActionPolicy" and not policy.training
        own = _weights(policy)
        assert own.keys() == saved.keys() and all(torch.equal(own[k], saved[k]) for k in saved)
    assert saved_policy_dir(run) == (run / "checkpoints" / "00000002" / "pretrained_model").resolve()


def test_a_damaged_step_or_another_family_is_refused_by_name(run):
    with pytest.raises(NavmemError, match="a saved 'toy-action-cnn' policy, not 'hiermem'"):
        load_policy(run, policy="hiermem")
    weights = run / "checkpoints" / "00000002" / "pretrained_model" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-10])
    with pytest.raises(NavmemError, match="model.safetensors: truncated"):
        load_policy(run)


def test_a_shared_policy_is_built_once_until_its_files_change(run, tmp_path):
    first = shared_policy(run)
    assert shared_policy(run / "checkpoints" / "latest") is first  # the same saved policy, another form
    saved = load_file(str(run / "checkpoints" / "00000002" / "pretrained_model" / "model.safetensors"))
    own = _weights(first)
    assert all(torch.equal(own[k], saved[k]) for k in saved) and not first.training
    with pytest.raises(NavmemError, match="not 'hiermem'"):
        shared_policy(run, policy="hiermem")  # another family asked for: loaded anew, and refused
    bare = tmp_path / "bare"
    shutil.copytree(run / "checkpoints" / "00000002" / "pretrained_model", bare)
    again = shared_policy(bare)
    assert again is not first and shared_policy(bare) is again
    config = bare / "config.json"
    config.write_text(config.read_text() + "\n")  # rewritten in place: another size
    assert shared_policy(bare) is not again


def test_the_flat_layout_is_refused_with_the_command_that_converts_it(tmp_path):
    old = tmp_path / "old"
    shutil.copytree(OLD_RUN, old, symlinks=True)
    for form in (old, old / "checkpoints" / "latest", old / "checkpoints" / "00000002"):
        with pytest.raises(NavmemError) as err:
            load_policy(form)
        message = str(err.value)
        assert len(message.splitlines()) == 1 and f"navmem train --upgrade {old}" in message


def _astra(directory: Path) -> None:
    from navmem.policies.astra.trainable import AstraTrainConfig, TrainableAstra

    config = AstraTrainConfig(frame_height=32, frame_width=32)
    torch.manual_seed(0)
    save_pretrained(TrainableAstra(config), directory, "astra", json.loads(json.dumps(dataclasses.asdict(config))), 0)


def _hiermem(directory: Path) -> None:
    from navmem.policies.hiermem.trainable import HierMemTrainConfig, TrainableHierMem

    config = HierMemTrainConfig(image_size=32, vision_hidden=32, hidden_size=64, num_layers=1, vision_layers=1)
    torch.manual_seed(0)
    save_pretrained(TrainableHierMem(config), directory, "hiermem", dataclasses.asdict(config), 0)


@pytest.mark.parametrize("family", ["toy-action-cnn", "astra", "hiermem"])
def test_loading_a_saved_policy_imports_nothing_of_the_training_code(run, tmp_path, family):
    directory = run
    if family == "astra":
        _astra(directory := tmp_path / "astra")
        assert (directory / "tokenizer").is_dir()
    elif family == "hiermem":
        _hiermem(directory := tmp_path / "hiermem")
        assert (directory / "tokenizer.json").is_file()
    code = ("import sys\n"
            "from navmem.policies.loading import load_policy\n"
            f"policy = load_policy({str(directory)!r}, policy={family!r})\n"
            "print(type(policy).__name__)\n"
            "print(sorted(m for m in sys.modules if m == 'navmem.train' or m.startswith('navmem.train.')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin", "HF_HUB_OFFLINE": "1"}).stdout
    kind, imported = out.strip().splitlines()[-2:]
    assert kind == {"toy-action-cnn": "ToyActionPolicy", "astra": "QwenNavigator", "hiermem": "HierMemPolicy"}[family]
    assert imported == "[]"
