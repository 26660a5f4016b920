"""`navmem train`: the recipe list, a run through the CLI, and bad input as one line, exit 2, nothing written."""

from __future__ import annotations

import pytest
from train_helpers import SMALL_SETS

from navmem.cli.main import main
from navmem.train.recipes.toy_cpu import ToyDataConfig, generated_dataset


def _sets(*items: str) -> list[str]:
    return [a for item in (*SMALL_SETS, *items) for a in ("--set", item)]


def test_list_prints_one_line_per_recipe(capsys):
    assert main(["train", "--list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == ["toy-cpu", "hiermem-cpu", "astra-cpu", "astra-3b", "hiermem-7b",
                                              "hiermem-0.5b", "vision-cpu"]


def test_a_run_through_the_cli(action_data, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "toy-cpu", "--out", str(run), "--data", str(action_data), "--quiet",
            *_sets("train.steps=4", "train.batch_size=8", "train.checkpoint_every=2", "train.eval_every=2")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "finished at step 4" in out and "evaluation: split val_unseen" in out
    for name in ("run.json", "metrics.jsonl", "report.md", "loss.png", "eval.json", "checkpoints/latest/training_state/checkpoint.json"):
        assert (run / name).is_file(), name
    assert (run / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (run / "report.md").read_text()
    assert "![loss curves](loss.png)" in report and "steps done: 4 of 4" in report
    assert main(args) == 0  # the same command again: nothing left to train
    assert "already finished at step 4" in capsys.readouterr().out


@pytest.fixture(scope="module")
def val_only_data(tmp_path_factory):
    """A dataset of one val_unseen house: it holds no training samples."""
    return generated_dataset(ToyDataConfig(houses="4", episodes_per_house=1, render_size=32),
                             tmp_path_factory.mktemp("val-only") / "vlmb")


@pytest.mark.parametrize("case", ["unknown recipe", "unbuilt recipe", "unknown key", "wrong type", "minutes 0",
                                  "no data dir", "empty data dir", "not a dataset", "no training samples"])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, tmp_path, capsys, request):
    run = tmp_path / "run"
    recipe, extra, words = "toy-cpu", [], []
    if case == "unknown recipe":
        recipe, words = "toy-gpu", ["unknown recipe 'toy-gpu'", "toy-cpu"]
    elif case == "unbuilt recipe":
        # a listed recipe whose module is not in this install (every shipped recipe is built now)
        from navmem.train import recipe as recipe_table

        request.getfixturevalue("monkeypatch").setitem(
            recipe_table.RECIPES, "ghost-cpu", ("navmem.train.recipes.ghost_cpu", "a recipe not built here"))
        recipe, words = "ghost-cpu", ["recipe 'ghost-cpu' is not built"]
    elif case == "unknown key":
        extra, words = _sets("train.stepz=3"), ["train.stepz", "unknown key", "train.steps"]
    elif case == "wrong type":
        extra, words = _sets("train.batch_size=eight"), ["train.batch_size=eight", "int"]
    elif case == "minutes 0":
        extra, words = ["--minutes", "0"], ["--minutes must be > 0"]
    elif case == "no data dir":
        extra, words = ["--data", str(tmp_path / "nowhere")], ["nowhere: no such directory"]
    elif case == "empty data dir":
        (tmp_path / "empty").mkdir()
        extra, words = ["--data", str(tmp_path / "empty")], ["empty directory, not a navmem dataset"]
    elif case == "not a dataset":
        (tmp_path / "notes").mkdir()
        (tmp_path / "notes" / "a.txt").write_text("hello")
        extra, words = ["--data", str(tmp_path / "notes")], ["info.json: missing"]
    else:
        extra = ["--data", str(request.getfixturevalue("val_only_data"))]
        words = ["no action samples of the train split"]
    assert main(["train", recipe, "--out", str(run), "--quiet", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("navmem train: error: ")
    for w in words:
        assert w in err
    assert not run.exists()


def test_corrupt_checkpoint_through_the_cli(action_data, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "toy-cpu", "--out", str(run), "--data", str(action_data), "--quiet",
            *_sets("train.steps=2", "train.batch_size=8", "train.eval_every=0")]
    assert main(args) == 0
    weights = run / "checkpoints" / "latest" / "pretrained_model" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "model.safetensors: truncated" in err
