"""`navmem bench train|gpu|frames` run at toy size: the GPU benchmark's dry run on CPU, the CPU training-step
table, the frame storage options."""

from __future__ import annotations

import json

import pytest

from navmem.cli.main import main


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> list[str]:
    assert main(list(argv)) == 0
    return capsys.readouterr().out.splitlines()


def test_gpu_dry_run_passes_on_cpu(capsys: pytest.CaptureFixture[str]) -> None:
    lines = [json.loads(ln) for ln in _run(capsys, "bench", "gpu", "--dry-run") if ln.startswith("{")]
    kinds = {ln.get("kind") for ln in lines}
    assert lines[0]["kind"] == "setup" and lines[0]["dry_run"] is True
    assert "train_step" in kinds and "decision" in kinds and lines[-1]["kind"] == "summary"
    assert all(ln["loss"] > 0 for ln in lines if ln.get("kind") == "train_step")


def test_cpu_training_step_table(capsys: pytest.CaptureFixture[str]) -> None:
    out = _run(capsys, "bench", "train", "--rates", "64", "--frames", "3", "--repeats", "1")
    row = json.loads(out[0])
    assert (row["rate"], row["frames"], row["tokens_per_frame"], row["frame_hw"]) == (64, 3, 4, [400, 352])
    assert row["s_per_iter"] > 0 and row["peak_mem_mb"] >= 0
    assert out[-1].startswith("| 64x | 3 | 4 |")


def test_frame_storage_options_round_trip(capsys: pytest.CaptureFixture[str]) -> None:
    out = json.loads("\n".join(_run(capsys, "bench", "frames", "--houses", "1", "--episodes", "1",
                                    "--size", "32", "--steps", "6")))
    results = out["results"]
    assert {"png_files", "jpg_files", "store_png_parquet"} <= set(results)
    # PNG (in files or in the store's parquet) is lossless; JPEG is not
    assert results["png_files"]["max_abs_error"] == 0 and results["store_png_parquet"]["max_abs_error"] == 0
    assert results["png_files"]["deterministic"] is True
    assert out["frames"] > 0 and out["episodes"] == 1
    assert ("mp4_lossy" in results) != ("skipped" in out)  # measured with PyAV, said to be skipped without


def test_bench_flags_out_of_range_are_one_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "train", "--rates", "0"]) == 2
    assert "--rates must lie in 1..64" in capsys.readouterr().err


def test_gpu_without_cuda_says_it_skipped(capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert [json.loads(ln) for ln in _run(capsys, "bench", "gpu")] == [
        {"skipped": "no CUDA device (use --dry-run to check the code path on CPU)"}]


def test_agent_step_cost_by_phase_and_replanning_compared(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    from navmem.data.pipelines.moveto import MoveToConfig, sample_moveto
    from navmem.episode import save_episodes

    path = tmp_path / "episodes.json.gz"
    save_episodes(path, sample_moveto([14], 1, 1, seed=5, config=MoveToConfig(size=32)).episodes)
    out = [json.loads(ln) for ln in _run(capsys, "bench", "agent", "--episodes", str(path), "--size", "32",
                                         "--height", "32", "--max-steps", "12", "--compare-replanning",
                                         "--set", "planner=map", "--set", "rate=4", "--set", "decide_every=4")]
    always, reuse, summary = out
    assert (always["replanning"], reuse["replanning"]) == ("always", "reuse")
    assert always["steps"] == reuse["steps"] == 12 and always["decisions"] >= 3  # the first step and every 4th
    for line in (always, reuse):
        assert line["step_ms"] >= max(line["decide_ms"], line["bank_ms"], line["plan_ms"], line["map_ms"]) > 0
    assert summary["same_actions"] is True and summary["step_reuse_over_always"] > 0
    assert main(["bench", "agent", "--episodes", str(path), "--episode", "3"]) == 2
    assert "--episode 3: the file holds 1 episode(s)" in capsys.readouterr().err
