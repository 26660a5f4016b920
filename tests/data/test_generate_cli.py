"""`navmem generate` as a process: kill -9 during a real pipeline, then the same command, equals an
uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from data_helpers import dataset_fingerprint, scenes

from navmem.data.generation import generate_dataset
from navmem.data.pipelines import resolve_pipeline
from navmem.data.store.dataset import open_dataset

REPO = Path(__file__).resolve().parent.parent.parent


def _real_pipeline() -> tuple[str, list[str]]:
    """A real pipeline and small options for it (the CLI runs real pipelines only)."""
    return "frontier", ["--episodes-per-house", "1", "--max-steps", "40", "--size", "32"]


def _cli(out: Path, houses: str, workers: int, options: list[str], name: str) -> list[str]:
    return [sys.executable, "-m", "navmem.cli.main", "generate", name, "--houses", houses, "--out", str(out),
            "--workers", str(workers), "--quiet", "--json", *options]


def test_cli_kill_9_then_same_command_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    name, options = _real_pipeline()
    # The uninterrupted run, in this process (the same config the command line builds).
    import argparse

    from navmem.cli import generate as cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args([name, "--houses", "0:4", "--out", str(tmp_path / "whole"), *options])
    spec = resolve_pipeline(name)
    given = vars(args)
    overrides = {o.dest: given[o.dest] for o in cli.config_options(spec.config_class) if o.dest in given}
    generate_dataset(spec, scenes(0, 1, 2, 3), cli.build_config(spec.config_class, overrides, None), tmp_path / "whole",
                     workers=1, progress=False)
    killed = tmp_path / "killed"
    proc = subprocess.Popen(_cli(killed, "0:4", 1, options, name), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None and not list((killed / "data").glob("shard-*")):
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert not (killed / "meta" / "info.json").exists()
    again = subprocess.run(_cli(killed, "0:4", 1, options, name), cwd=REPO, capture_output=True, text=True,
                           timeout=300)
    assert again.returncode == 0, again.stderr
    assert "samples/min" in again.stdout and "rejected:" in again.stdout
    summary = json.loads(again.stdout.strip().splitlines()[-1])
    assert summary["pipeline"] == name and summary["scenes_resumed"] >= 1
    assert summary["samples"] == open_dataset(killed).samples.num_rows
    assert dataset_fingerprint(killed) == dataset_fingerprint(tmp_path / "whole")
