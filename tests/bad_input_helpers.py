"""What the bad-input tests share: the placeholders of their command lines and the checks that a
refusal is one line and leaves nothing half-written (`test_bad_input.py`, `test_work_failures.py`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from navmem.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "eval"))  # real_episodes: hand-sampled episodes in a real house


@pytest.fixture
def paths(tmp_path) -> dict[str, str]:
    """Placeholders of the cases: a fresh --out, an existing file, valid episodes and VLN-CE files."""
    from real_episodes import sample_real_episodes

    from navmem.episode import save_episodes

    eps = tmp_path / "episodes.json.gz"
    save_episodes(eps, sample_real_episodes(1, 0))
    file = tmp_path / "a_file.txt"
    file.write_text("keep me\n")
    vlnce = {"episodes": [{"instruction": {"instruction_text": "Turn left and stop."}}]}
    files = {"vlnce": vlnce, "vlnce_nan": {"episodes": [{"x": float("nan")}]}}
    files["vlnce_long"] = {"episodes": [{"instruction": {"instruction_text": "go " * 10_000}}]}
    out = {}
    for name, data in files.items():
        (tmp_path / f"{name}.json").write_text(json.dumps(data))
        out[name] = str(tmp_path / f"{name}.json")
    (tmp_path / "vlnce_deep.json").write_text("{" + '"a":{' * 4999 + "}" * 5000)
    out["vlnce_deep"] = str(tmp_path / "vlnce_deep.json")
    return {**out, "out": str(tmp_path / "out"), "file": str(file), "eps": str(eps),
            "long": str(tmp_path / ("n" * 300)), "root": str(tmp_path)}


def assert_nothing_half_written(root: Path) -> None:
    """No temporary file anywhere under `root`; every results line complete JSON; JSON files valid."""
    for p in root.rglob("*"):
        assert ".tmp" not in p.name, f"left behind: {p}"
        if p.is_file() and p.name.endswith(".jsonl"):
            data = p.read_bytes()
            assert not data or data.endswith(b"\n"), f"torn line in {p}"
            for line in data.splitlines():
                json.loads(line)
        elif p.is_file() and p.suffix == ".json" and p.parent != root:  # not the test's own input files
            json.loads(p.read_text())


def run_main(argv: list[str], capsys) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


def assert_one_line(err: str, pattern: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line, got: {err!r}"
    assert "Traceback" not in err
    import re

    assert re.search(pattern, lines[0]), f"{pattern!r} not in {lines[0]!r}"
