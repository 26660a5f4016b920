"""`navmem demo` end to end: a reduced run by default, the full default demo when `-m slow`."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("navmem.data.pipelines.moveto")
pytest.importorskip("navmem.sim.embedded")
pytest.importorskip("navmem.agents.factory")

from navmem.cli.main import main  # noqa: E402


def check_demo(out, agents, capsys) -> dict:
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary) == sorted(agents)
    report = (out / "report.md").read_text()
    for agent in agents:
        metrics = json.loads((out / agent / "metrics.json").read_text())
        assert metrics["success_rate"] == summary[agent]["success_rate"]
        assert f"[{agent}]({agent}/report.md)" in report
        assert (out / agent / "report.md").exists()
        assert agent in printed
    return summary


def test_small_demo(tmp_path, capsys):
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--houses", "2", "--per-house", "2", "--chain-houses", "1",
            "--agents", "random,oracle", "--size", "64", "--report-samples", "1", "--train-minutes", "0"]
    assert main(args) == 0
    summary = check_demo(out, ["random", "oracle"], capsys)
    assert summary["oracle"]["success_rate"] == 1.0
    oracle = json.loads((out / "oracle" / "metrics.json").read_text())
    assert oracle["num_chain_episodes"] >= 1 and oracle["spl"] >= 0.9
    # A rerun resumes: the episodes regenerate byte-identically and every agent's run is complete.
    before = (out / "oracle" / "results.jsonl").read_bytes()
    assert main(args) == 0
    assert (out / "oracle" / "results.jsonl").read_bytes() == before


def test_rerun_after_the_episodes_changed_sets_the_old_run_aside(tmp_path, capsys):
    # After an upgrade the regenerated episodes differ from those the old run used; eval refuses
    # to mix them, so the demo moves the old run to OUT/stale/ (keeping its files) and reruns.
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--houses", "1", "--per-house", "1", "--chain-houses", "0",
            "--agents", "oracle", "--size", "48", "--report-samples", "0", "--train-minutes", "0"]
    assert main(args) == 0
    run_json = out / "oracle" / "run.json"
    config = json.loads(run_json.read_text())
    config["episodes_sha256"] = "0123456789abcdef" * 4  # as if made for other episodes
    run_json.write_text(json.dumps(config))
    old_results = (out / "oracle" / "results.jsonl").read_bytes()
    capsys.readouterr()
    assert main(args) == 0
    moved = out / "stale" / "oracle-0123456789ab"
    assert (moved / "results.jsonl").read_bytes() == old_results
    assert "moved it to" in capsys.readouterr().err
    assert json.loads(run_json.read_text())["episodes_sha256"] != config["episodes_sha256"]
    assert json.loads((out / "oracle" / "metrics.json").read_text())["success_rate"] == 1.0
    # a current run is left in place
    before = (out / "oracle" / "results.jsonl").read_bytes()
    assert main(args) == 0
    assert (out / "oracle" / "results.jsonl").read_bytes() == before
    assert sorted(p.name for p in (out / "stale").iterdir()) == ["oracle-0123456789ab"]


def test_the_demo_trains_hiermem_cpu_and_evaluates_its_checkpoint_beside_the_baselines(tmp_path, capsys):
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--houses", "1", "--per-house", "2", "--chain-houses", "0",
            "--agents", "oracle", "--report-samples", "1", "--max-steps", "60",
            "--train-minutes", "0.15", "--train-houses", "5"]
    assert main(args) == 0
    check_demo(out, ["oracle", "hiermem"], capsys)
    run = json.loads((out / "hiermem" / "run.json").read_text())
    latest = (out / "train" / "checkpoints" / "latest").resolve()
    assert run["agent"] == "hiermem" and run["checkpoint"] == str(latest)
    report = (out / "report.md").read_text()
    assert "## Training (hiermem-cpu)" in report and "train/loss.png" in report
    assert (out / "train" / "loss.png").is_file()
    # houses 0-4: the four train-split ones train, house 4 (val_unseen) gives only the held-out loss
    info = json.loads((out / "train" / "data" / "meta" / "info.json").read_text())
    assert info["houses"] == [0, 1, 2, 3, 4]
    # a rerun resumes the training from its checkpoint and leaves the evaluation as it was
    before = (out / "hiermem" / "results.jsonl").read_bytes()
    assert main(args) == 0
    assert (out / "hiermem" / "results.jsonl").read_bytes() == before


def test_unknown_agent(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--agents", "random,nobody"]) == 2
    assert "unknown agent" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_full_demo(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    summary = check_demo(out, ["random", "oracle", "frontier", "hiermem"], capsys)
    assert summary["oracle"]["success_rate"] == 1.0
    assert summary["random"]["success_rate"] < summary["frontier"]["success_rate"]
