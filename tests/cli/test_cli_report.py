"""`navmem report` prints the bytes the two table scripts it replaced printed on the same runs
(tests/cli/data/*.md, captured from them before they were removed), from a sweep's directory or
from run directories."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from navmem.cli.main import main
from navmem.train.sweep import PLAN, load_sweep, plan_record
from report_runs import ablation_runs, table4_runs

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).parent / "data"


def _report(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(["report", *argv]) == 0
    return capsys.readouterr().out


def _as_sweep(root: Path, experiment: str) -> Path:
    (root / PLAN).write_text(json.dumps(plan_record(load_sweep(ROOT / "experiments" / experiment))))
    return root


def test_ablation_table_from_the_sweep_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _as_sweep(ablation_runs(tmp_path / "abl"), "hiermem_ablations.toml")
    assert _report(capsys, str(root)) == (DATA / "ablation.md").read_text()


def test_table4_from_the_sweep_directory_and_from_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    expected = (DATA / "table4.md").read_text()
    root = table4_runs(tmp_path / "grid")
    runs = [str(root / name) for name in ("r64_m100", "r4_m100", "r16_m50")]
    assert _report(capsys, "--table", "table4", *runs) == expected  # sorted by (rate, memory)
    assert _report(capsys, str(_as_sweep(root, "astra_table4.toml"))) == expected


def test_table4_cells_read_the_sub_tasks_and_the_held_out_loss(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = _report(capsys, "--table", "table4", str(table4_runs(tmp_path) / "r16_m50")).splitlines()
    assert len(out) == 3, out
    cells = [c.strip() for c in out[2].strip("|").split("|")]
    assert cells[:2] == ["16x", "50"]
    # 3 of 5 sub-tasks succeed; each success walks 4 m for a 2 m start distance: SPL 0.5 each
    assert cells[2].startswith("0.600 [") and cells[2].endswith("(n=5)")
    assert cells[3].startswith("0.300 [")
    assert cells[4] == "0.000"  # no episode has every sub-task right
    assert cells[5].startswith("0.333 [") and cells[5].endswith("(n=3)")  # revisits: 2 of 3 right, SPL 0.5
    assert cells[6].startswith("0.000 [") and cells[6].endswith("(n=3)")
    assert cells[7] == "0.900" and cells[8] == "0.875 (step 300)"


def test_a_run_without_a_table_or_a_directory_is_a_one_line_error(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path)]) == 2
    assert "--table is required" in capsys.readouterr().err
    assert main(["report", "--table", "ablation", str(tmp_path / "missing")]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_a_run_given_without_its_sweep_is_labelled_by_its_name(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    root = ablation_runs(tmp_path)
    lines = _report(capsys, "--table", "ablation", str(root / "hm_tse"), str(root / "short_only")).splitlines()
    assert lines[2].startswith("| hm_tse | 0.333 [") and lines[2].endswith("| 0.35 | 1.125 | - |")
    assert lines[3] == "| short_only | (not run) | | | | | - |"
