"""The `navmem` entry point: help, version, and one-line errors."""

from __future__ import annotations

import subprocess
import sys

from navmem.cli.main import main


def test_help_lists_verbs(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for verb in ("house", "episodes", "eval", "demo", "bench"):
        assert verb in out


def test_version():
    result = subprocess.run([sys.executable, "-m", "navmem.cli.main", "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and "navmem" in result.stdout
