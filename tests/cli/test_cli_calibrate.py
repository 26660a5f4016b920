"""Where `navmem calibrate` writes its result by default, and its bad input (the calibrations themselves
run in tests/train/test_hiermem_recipe.py and test_astra_recipe.py on tiny trained runs)."""

from __future__ import annotations

from pathlib import Path

import pytest

from navmem.cli.calibrate import result_path
from navmem.cli.main import main
from navmem.errors import NavmemError


def test_the_result_lies_in_the_run_beside_its_checkpoints(tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "checkpoints" / "00000004").mkdir(parents=True)
    want = run / "calibration_stop.json"
    assert result_path(run, "stop") == want
    assert result_path(run / "checkpoints" / "00000004", "stop") == want
    assert result_path(run / "checkpoints" / "latest", "target") == run / "calibration_target.json"
    with pytest.raises(NavmemError, match="give --json PATH"):
        result_path(tmp_path / "saved_policy", "stop")


def test_a_missing_checkpoint_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "stop", str(tmp_path / "nope"), str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no such directory" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as done:  # argparse refuses it, in one line
        main(["calibrate", "target", str(tmp_path), str(tmp_path), "--chunks", "0"])
    assert done.value.code == 2 and "--chunks: must lie in 1..1000000, got 0" in capsys.readouterr().err
