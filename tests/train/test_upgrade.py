"""`navmem train --upgrade RUN` on a run written in the flat layout of earlier versions: same bytes, resumable.

The fixture (tests/train/fixtures/old_run) is a toy run of three steps that `navmem train` wrote before
the layout changed (tiny sizes, on the `action_data` dataset of conftest.py), stopped by its time budget
after step 2 and kept as it was written.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from navmem.cli.main import main
from navmem.errors import NavmemError
from navmem.train.loop import train
from navmem.train.report import read_metrics

OLD_RUN = Path(__file__).resolve().parent / "fixtures" / "old_run"
FIXTURE_POLICY = {"frame_size": 8, "history": 1, "channels": 2, "hidden": 4, "vocab_buckets": 8, "text_dim": 2}
FIXTURE_TRAIN = {"batch_size": 4, "warmup_steps": 1, "checkpoint_every": 2, "eval_every": 0, "eval_batches": 1,
                 "keep_checkpoints": 1}


def _fixture_recipe(steps: int = 3):
    from navmem.train.recipes.toy_cpu import RECIPE

    sections = RECIPE.sections()
    sections["policy"] = dataclasses.replace(sections["policy"], **FIXTURE_POLICY)
    sections["train"] = dataclasses.replace(sections["train"], steps=steps, **FIXTURE_TRAIN)
    return RECIPE.with_sections(sections)


@pytest.fixture()
def old_run(tmp_path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(OLD_RUN, copy, symlinks=True)
    return copy


def test_upgrade_moves_every_file_into_the_new_layout_unchanged(old_run, capsys):
    step = old_run / "checkpoints" / "00000002"
    before = {p.name: p.read_bytes() for p in step.iterdir()}
    assert main(["train", "--upgrade", str(old_run)]) == 0
    assert capsys.readouterr().out.strip() == f"navmem train --upgrade {old_run}: converted the checkpoints of steps 2"
    assert (old_run / "checkpoints" / "latest").resolve() == step.resolve()
    moved = {"trainable.safetensors": "pretrained_model/model.safetensors",
             "config.json": "pretrained_model/train_config.json", "optimizer.pt": "training_state/optimizer.pt",
             "scheduler.pt": "training_state/scheduler.pt", "rng-0.json": "training_state/rng-0.json"}
    for old, new in moved.items():
        assert (step / new).read_bytes() == before[old], new
    policy = json.loads(before["policy.json"])
    saved = json.loads((step / "pretrained_model" / "config.json").read_text())
    assert (saved["policy"], saved["config"], saved["seed"], saved["lora"]) == (policy["policy"], policy["config"], 0, None)
    manifest = json.loads((step / "training_state" / "checkpoint.json").read_text())
    old_manifest = json.loads(before["checkpoint.json"])
    assert {k: manifest[k] for k in ("step", "epoch", "batch_offset", "config_hash", "data_fingerprint", "loss")} == \
        {k: old_manifest[k] for k in ("step", "epoch", "batch_offset", "config_hash", "data_fingerprint", "loss")}
    assert sorted(p.name for p in step.iterdir()) == ["pretrained_model", "training_state"]
    assert main(["train", "--upgrade", str(old_run)]) == 0  # a rerun has nothing left to do
    assert capsys.readouterr().out.strip().endswith(": already up to date")


def test_an_upgraded_run_resumes_and_an_old_one_is_refused_by_name(old_run, action_data, tmp_path):
    with pytest.raises(NavmemError, match=f"convert its run with `navmem train --upgrade {old_run}`"):
        train(_fixture_recipe(), old_run, data_dir=action_data, progress=False)
    assert main(["train", "--upgrade", str(old_run)]) == 0
    result = train(_fixture_recipe(), old_run, data_dir=action_data, progress=False)
    assert (result.resumed_from, result.step) == (2, 3)
    assert [r["step"] for r in read_metrics(old_run / "metrics.jsonl") if "loss" in r] == [1, 2, 3]


def test_a_damaged_old_checkpoint_is_not_converted(old_run, capsys):
    weights = old_run / "checkpoints" / "00000002" / "trainable.safetensors"
    weights.write_bytes(weights.read_bytes()[:-7])
    assert main(["train", "--upgrade", str(old_run)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "trainable.safetensors: truncated" in err
    assert (old_run / "checkpoints" / "00000002" / "checkpoint.json").is_file()  # left as it was
    assert not list((old_run / "checkpoints").glob(".*"))
