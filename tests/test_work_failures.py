"""Failures while working: a full disk, Ctrl-C, a closed pipe, a read-only directory.

Each ends in one line on stderr and the exit code a user expects (2, 130, 141 or a quiet 0), and
leaves `--out` resumable: no temporary file, no torn results line. Some run the real `navmem`
process to see what a user sees.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from bad_input_helpers import ROOT, assert_nothing_half_written, assert_one_line, paths, run_main  # noqa: F401

from navmem.cli.main import main

ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
NAVMEM = [sys.executable, "-m", "navmem.cli.main"]


def _eval_argv(eps: str, out: Path, *extra: str) -> list[str]:
    return ["eval", "--agent", "random", "--episodes", eps, "--out", str(out), "--size", "16",
            "--max-steps", "30", "--report-samples", "0", *extra]


@pytest.fixture
def three_episodes(tmp_path) -> str:
    from real_episodes import sample_real_episodes

    from navmem.episode import save_episodes

    path = tmp_path / "three.json.gz"
    save_episodes(path, sample_real_episodes(3, 0))
    return str(path)


@pytest.mark.parametrize("fail_at", [1, 3], ids=["writing-run-json", "writing-second-result"])
def test_disk_full_leaves_no_temporary_file_or_torn_line(tmp_path, capsys, monkeypatch, three_episodes, fail_at):
    out = tmp_path / "run"
    real_fsync, calls = os.fsync, []

    def fsync(fd: int) -> None:  # the disk fills up at the `fail_at`-th durable write
        if stat.S_ISDIR(os.fstat(fd).st_mode):  # a directory fsync (after a rename) writes no data
            return real_fsync(fd)
        calls.append(fd)
        if len(calls) >= fail_at:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    code, err = run_main(_eval_argv(three_episodes, out), capsys)
    assert code == 2
    assert_one_line(err.replace("navmem eval: 0 of 3", "").strip().splitlines()[-1], r"disk full under .*run \(ENOSPC\)")
    assert_nothing_half_written(out)
    results = out / "results.jsonl"
    assert (results.read_bytes().count(b"\n") if results.exists() else 0) == max(0, fail_at - 2)
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert main(_eval_argv(three_episodes, out)) == 0  # space again: the run resumes and finishes
    assert results.read_bytes().count(b"\n") == 3


def _mount(*args: str) -> bool:
    if os.geteuid() != 0 or not sys.platform.startswith("linux"):
        return False
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def test_disk_full_on_a_real_small_file_system(tmp_path, capsys, three_episodes):
    disk = tmp_path / "disk"
    disk.mkdir()
    if not _mount("-t", "tmpfs", "-o", "size=8k", "tmpfs", str(disk)):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        code, err = run_main(_eval_argv(three_episodes, disk / "run", "--max-steps", "200"), capsys)
        assert code == 2
        assert "disk full" in err.strip().splitlines()[-1] and "Traceback" not in err
        assert_nothing_half_written(disk)
    finally:
        subprocess.run(["umount", str(disk)], check=True)


@pytest.fixture
def read_only_dir(tmp_path):
    """A directory nobody can write to: a read-only bind mount as root, else mode 0555."""
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() == 0:
        if not _mount("--bind", "-o", "ro", str(ro), str(ro)):
            pytest.skip("cannot make a read-only mount here")
        yield ro
        subprocess.run(["umount", str(ro)], check=True)
    else:
        ro.chmod(0o555)
        yield ro
        ro.chmod(0o755)


@pytest.mark.parametrize("verb", ["house", "eval"], ids=["house", "eval"])
def test_out_under_a_read_only_directory(read_only_dir, capsys, three_episodes, verb):
    out = read_only_dir / "out"
    argv = ["house", "--seed", "1", "--out", str(out)] if verb == "house" else _eval_argv(three_episodes, out)
    code, err = run_main(argv, capsys)
    assert code == 2
    assert_one_line(err, r"(is on a read-only file system|is not writable \(permission denied\))")
    assert not out.exists()


def test_ctrl_c_in_a_verb_is_one_line_and_130(monkeypatch, capsys, paths):
    import navmem.cli.primitives as primitives

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(primitives, "run", interrupted)
    code, err = run_main(["primitives", paths["vlnce"]], capsys)
    assert code == 130
    assert_one_line(err, r"^navmem primitives: interrupted; rerun the same command to resume$")


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_during_eval_leaves_a_resumable_run(tmp_path):
    from real_episodes import sample_real_episodes

    from navmem.episode import save_episodes

    # Twelve long episodes: after the first result lands there is still work for seconds, so the
    # interrupt arrives mid-run even when a loaded machine delays this process.
    episodes = tmp_path / "twelve.json.gz"
    save_episodes(episodes, sample_real_episodes(12, 0))
    out = tmp_path / "run"
    argv = [*NAVMEM, *_eval_argv(str(episodes), out, "--max-steps", "400", "--set", "p_stop=0")]
    # The child must take SIGINT as a terminal would deliver it: a pytest worker that ran other
    # tests first (Ray, process pools) may hold SIGINT ignored, and an ignored disposition is inherited.
    proc = subprocess.Popen(argv, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    results = out / "results.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and not (results.exists() and results.stat().st_size):
        time.sleep(0.02)
    if proc.poll() is not None:
        pytest.fail(f"the run ended before it could be interrupted: {proc.stderr.read()}")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    err = proc.stderr.read()
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == "navmem eval: interrupted; rerun the same command to resume"
    assert_nothing_half_written(out)
    done = results.read_bytes().count(b"\n")
    assert 1 <= done < 12
    rerun = subprocess.run(argv, env=ENV, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    ids = [json.loads(line)["episode_id"] for line in results.read_text().splitlines()]
    assert sorted(ids) == sorted(set(ids)) and len(ids) == 12


def test_closed_stdout_ends_quietly(paths):
    proc = subprocess.Popen([*NAVMEM, "primitives", paths["vlnce"], "--json"], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before anything is written
    assert proc.wait(timeout=60) == 141
    assert proc.stderr.read() == b""


def test_bench_sim_into_head_ends_quietly(tmp_path):
    cmd = " ".join([*NAVMEM, "bench", "sim", "--steps", "1", "--repeats", "1", "--resolutions", "16",
                    "--renderers", "numpy", "--field-runs", "1", "--follower-steps", "1"])
    script = f"{cmd} 2>{tmp_path / 'err'} | head -1; echo status=${{PIPESTATUS[0]}}"
    proc = subprocess.run(["bash", "-c", script], env=ENV, capture_output=True, text=True, timeout=120)
    first, status = proc.stdout.strip().splitlines()
    assert json.loads(first)["measure"] == "setup"
    assert status in ("status=0", "status=141")
    assert (tmp_path / "err").read_text() == ""


@pytest.mark.parametrize(
    "argv, pattern",
    [
        ("house --seed -3 --out {out}", r"^navmem house: error: --seed: must be >= 0, got -3$"),
        ("eval --agent random --episodes {eps} --out {file}", r"exists and is not a directory$"),
        ("bench sim --resolutions 1000000", r"each size must lie in 16\.\.2048$"),
    ],
    ids=["negative-seed", "out-is-a-file", "unbounded-resolution"],
)
def test_the_real_process_prints_one_line(paths, argv, pattern):
    args = [a.format(**paths) for a in argv.split()]
    proc = subprocess.run([*NAVMEM, *args], env=ENV, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert_one_line(proc.stderr, pattern)
    assert not Path(paths["out"]).exists()
