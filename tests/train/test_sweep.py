"""`navmem sweep`: a grid of toy-cpu cells, each a normal training run then an evaluation, resumable,
with `--dry-run` printing the commands; a bad sweep file is a one-line error."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from train_helpers import SMALL_SETS

from navmem.cli.main import main
from navmem.train.sweep import load_sweep, stages

SWEEP = """
report = "ablation"

[train]
recipe = "toy-cpu"
set = [{sets}, "train.steps=2", "train.batch_size=8", "train.eval_every=2", "train.checkpoint_every=2"]
args = ["--quiet"]

[[eval]]
name = "eval_a1"
agent = "random"
checkpoint = ""  # the random agent reads none; the cells' trainings are what the grid tests
args = ["--max-steps", "5", "--size", "32", "--report-samples", "0"]

[[cell]]
name = "base"
label = "the toy policy"

[[cell]]
name = "wide"
label = "a wider toy policy"
set = ["policy.hidden=48"]
"""


@pytest.fixture
def sweep_file(tmp_path: Path) -> Path:
    path = tmp_path / "toy.toml"
    path.write_text(SWEEP.format(sets=", ".join(json.dumps(s) for s in SMALL_SETS)))
    return path


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep-episodes") / "ep"
    assert main(["episodes", "--houses", "0:1", "--per-house", "1", "--size", "32", "--out", str(out)]) == 0
    return out / "episodes.json.gz"


def test_dry_run_prints_each_cells_commands(sweep_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", str(sweep_file), "--out", str(tmp_path / "grid"), "--episodes", str(sweep_file),
                 "--set", "train.seed=3", "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[1] for ln in lines] == ["train", "eval", "train", "eval"]
    grid = tmp_path / "grid"
    assert f"--out {grid / 'wide'}" in lines[2] and lines[2].index("policy.hidden=48") < lines[2].index("train.seed=3")
    assert "--checkpoint" not in lines[1]  # the file's `checkpoint = ""`
    assert not grid.exists()  # a dry run writes nothing


def test_a_grid_runs_each_cell_as_a_normal_run_and_resumes(sweep_file: Path, episodes: Path, action_data: Path,
                                                           tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    grid = tmp_path / "grid"
    argv = ["sweep", str(sweep_file), "--out", str(grid), "--episodes", str(episodes), "--data", str(action_data)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    for cell in ("base", "wide"):
        assert (grid / cell / "checkpoints" / "latest").exists()
        assert json.loads((grid / cell / "eval_a1" / "metrics.json").read_text())["num_episodes"] == 1
        assert "finished at step 2" in (grid / f"{cell}.train.log").read_text()
    table = captured.out.splitlines()  # the file names a report: it is printed at the end
    assert len(table) == 4 and table[2].startswith("| the toy policy |") and table[3].startswith("| a wider toy")
    assert main(argv) == 0  # everything finished: every stage is skipped
    assert captured.err.count(": done\n") == 4 and capsys.readouterr().err.count("done before, skipped") == 4

    # an interrupted evaluation (its stage not marked done) reruns and the evaluation resumes itself
    (grid / ".done" / "wide.eval_a1").unlink()
    assert main(argv) == 0
    assert "wide eval_a1: done\n" in capsys.readouterr().err

    # a finished cell whose command the file now changes is refused, not silently kept
    assert main([*argv, "--set", "train.seed=1"]) == 2
    err = capsys.readouterr().err
    assert "cell base's train finished with another command" in err and err.count("\n") == 1


@pytest.mark.parametrize("text, words", [
    ("[[cell]]\nname = 'a'\n", "needs [train] or at least one [[eval]]"),
    ("[train]\nrecipe = 'toy-cpu'\n", "no [[cell]]"),
    ("[train]\nrecipe = 'toy-cpu'\n[[cell]]\nname = 'a/b'\n", "must be a directory name"),
    ("[train]\nrecipe = 'toy-cpu'\n[[cell]]\nname = 'a'\n[[cell]]\nname = 'a'\n", "listed twice"),
    ("[train]\nrecipe = 'toy-cpu'\nsteps = 3\n[[cell]]\nname = 'a'\n", "unknown key 'steps'"),
    ("[train\n", "not valid TOML"),
    ("[train]\nrecipe = 'toy-cpu'\n[[cell]]\nname = 'a'\nset = ['train.stepz=3']\n", "cell a: --set train.stepz=3: unknown key"),
    ("[train]\nrecipe = 'toy-cpu'\n[[cell]]\nname = 'a'\nset = ['train.steps=ten']\n", "expected an integer"),
])
def test_a_bad_sweep_file_is_one_line(text: str, words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["sweep", str(path), "--out", str(tmp_path / "grid"), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1


def test_eval_fields_come_from_the_cell_and_its_calibration(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text("[train]\nrecipe = 'astra-cpu'\n[calibrate]\nwhat = 'stop'\n"
                    "[[eval]]\nname = 'e'\nagent = 'vlm'\nset = ['max_frames={data.memory}', 't={calibrate.stop_threshold}']\n"
                    "[[cell]]\nname = 'c'\nset = ['data.memory=50']\n")
    sweep = load_sweep(path)
    ev = stages(sweep, tmp_path, sweep.cells[0], "E", None, {"stop_threshold": 0.35})[-1]
    assert ev.args[ev.args.index("--set") + 1:][:3] == ("max_frames=50", "--set", "t=0.35")
    assert ev.args[ev.args.index("--checkpoint") + 1] == str(tmp_path / "c" / "checkpoints" / "latest")
    dry = stages(sweep, tmp_path, sweep.cells[0], "E", None)[-1]
    assert "t={calibrate.stop_threshold}" in dry.args


@pytest.mark.parametrize("name, cells, per_cell", [("hiermem_ablations.toml", 8, ["train", "calibrate", "eval"]),
                                                   ("astra_table4.toml", 6, ["train", "eval", "eval"])])
def test_the_experiment_files_resolve_against_their_recipes(name: str, cells: int, per_cell: list[str],
                                                             tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = Path(__file__).resolve().parents[2] / "experiments" / name
    assert main(["sweep", str(path), "--out", str(tmp_path / "grid"), "--episodes", str(path), "--dry-run"]) == 0
    verbs = [line.split()[1] for line in capsys.readouterr().out.splitlines()]
    assert verbs == per_cell * cells
