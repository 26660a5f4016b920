"""`navmem --help` lists every verb with the one line its module says it does."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from navmem.cli.main import VERBS, main


def test_help_lists_each_verb_with_its_own_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps long lines
    assert "(see navmem" not in text
    for verb, module_name in VERBS.items():
        line = " ".join(importlib.import_module(module_name).HELP.split())
        assert f"{verb} {line}" in text, verb


def test_a_verb_runs_without_loading_the_others() -> None:
    code = ("import sys; from navmem.cli.main import build_parser; build_parser(['convert', '-h']);"
            "print(sorted(m for m in sys.modules if m.startswith('navmem.cli.') and m not in"
            " ('navmem.cli.main', 'navmem.cli.argtypes', 'navmem.cli.outdir')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['navmem.cli.convert']"
