"""Agent specs: what run.json records, what a resume refuses, and the factory's checks of a spec.

The runner parts use the plane double (tests/eval/eval_doubles.py); the last test evaluates a
saved tiny navigator through `navmem eval --agent vlm --checkpoint DIR` on the embedded simulator.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

import pytest
from eval_doubles import BACKEND, episode_set

from navmem.agents.base import AgentSpec
from navmem.agents.factory import build_agent, check_spec
from navmem.episode import save_episodes
from navmem.errors import NavmemError
from navmem.eval.config import EvalConfig, checkpoint_sha256
from navmem.eval.runner import evaluate
from navmem.sim.base import SimConfig

SIM = SimConfig(width=8, height=8)


@pytest.fixture(scope="module")
def episodes_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("eps") / "episodes.json.gz"
    save_episodes(path, episode_set(4, 1))
    return path


def _checkpoint(root: Path, payload: bytes = b"weights") -> Path:
    ckpt = root / "ckpt"
    (ckpt / "sub").mkdir(parents=True)
    (ckpt / "config.json").write_text('{"policy": "test"}')
    (ckpt / "sub" / "model.bin").write_bytes(payload)
    return ckpt


def _independent_hash(ckpt: Path) -> str:
    # The documented layout: each relative posix path, NUL, size, NUL, content; paths sorted.
    h = hashlib.sha256()
    for rel in sorted(["config.json", "sub/model.bin"]):
        data = (ckpt / rel).read_bytes()
        h.update(rel.encode() + b"\0" + str(len(data)).encode() + b"\0" + data)
    return h.hexdigest()


def _config(spec: AgentSpec | str, seed: int = 5) -> EvalConfig:
    return EvalConfig(agent=spec, seed=seed, max_steps=120, sim=SIM)


def test_a_name_is_a_spec_without_checkpoint_or_options():
    assert _config("walker").agent == AgentSpec("walker")
    spec = _config(AgentSpec("walker", None, {"b": "2", "a": "1"})).agent
    assert list(spec.options) == ["a", "b"]
    with pytest.raises(NavmemError, match="options are strings"):
        _config(AgentSpec("walker", None, {"a": 1}))  # type: ignore[dict-item]


def test_run_json_records_the_spec_and_results_carry_the_run_key(episodes_file, tmp_path):
    ckpt = _checkpoint(tmp_path)
    out = tmp_path / "run"
    spec = AgentSpec("walker", str(ckpt), {"wobble": "0.1"})
    evaluate(episodes_file, out, _config(spec), backend=BACKEND)
    run = json.loads((out / "run.json").read_text())
    assert run["agent"] == "walker" and run["checkpoint"] == str(ckpt)
    assert run["checkpoint_sha256"] == _independent_hash(ckpt) == checkpoint_sha256(ckpt)
    assert run["options"] == {"wobble": "0.1"}
    keys = {json.loads(line)["run_key"] for line in (out / "results.jsonl").read_text().splitlines()}
    assert keys == {run["run_key"]}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["agent"]["checkpoint_sha256"] == run["checkpoint_sha256"]


@pytest.mark.parametrize(
    "change, message",
    [
        ("checkpoint", r"checkpoint: .*ckpt != .*other"),
        ("content", r"checkpoint_sha256: [0-9a-f]{64} != [0-9a-f]{64}"),
        ("options", r"options\.wobble: 0\.1 != 0\.2"),
        ("no-checkpoint", r"checkpoint: .*ckpt != None"),
    ],
    ids=["other-checkpoint", "same-path-new-content", "other-option", "checkpoint-dropped"],
)
def test_resume_with_another_spec_is_refused_by_name(episodes_file, tmp_path, change, message):
    ckpt = _checkpoint(tmp_path)
    out = tmp_path / "run"
    evaluate(episodes_file, out, _config(AgentSpec("walker", str(ckpt), {"wobble": "0.1"})), backend=BACKEND,
             stop_after=2)
    before = (out / "results.jsonl").read_bytes()
    if change == "checkpoint":
        spec = AgentSpec("walker", str(shutil.copytree(ckpt, tmp_path / "other")), {"wobble": "0.1"})
    elif change == "content":
        (ckpt / "sub" / "model.bin").write_bytes(b"retrained")
        spec = AgentSpec("walker", str(ckpt), {"wobble": "0.1"})
    elif change == "options":
        spec = AgentSpec("walker", str(ckpt), {"wobble": "0.2"})
    else:
        spec = AgentSpec("walker", None, {"wobble": "0.1"})
    with pytest.raises(NavmemError, match="refusing to mix runs.*" + message):
        evaluate(episodes_file, out, _config(spec), backend=BACKEND)
    assert (out / "results.jsonl").read_bytes() == before


def test_results_of_another_run_are_refused_not_reported(episodes_file, tmp_path):
    walker, spinner = tmp_path / "walker", tmp_path / "spinner"
    evaluate(episodes_file, walker, _config("walker"), backend=BACKEND)
    evaluate(episodes_file, spinner, _config("spinner"), backend=BACKEND, stop_after=1)
    # Someone copies the walker's results into the spinner's run directory.
    shutil.copy(walker / "results.jsonl", spinner / "results.jsonl")
    with pytest.raises(NavmemError, match=r"results.jsonl:1: written by another run"):
        evaluate(episodes_file, spinner, _config("spinner"), backend=BACKEND)
    assert not (spinner / "metrics.json").exists()


def test_results_for_another_episode_list_are_refused(episodes_file, tmp_path):
    run = tmp_path / "run"
    evaluate(episodes_file, run, _config("walker"), backend=BACKEND, stop_after=2)
    # Same ids, other goals: run.json is rewritten to match, but the lines keep the old key.
    other = tmp_path / "other.json.gz"
    save_episodes(other, [e.__class__(**{**e.__dict__, "instruction": "x"}) for e in episode_set(4, 1)])
    fresh = tmp_path / "fresh"
    evaluate(other, fresh, _config("walker"), backend=BACKEND, stop_after=0)
    shutil.copy(fresh / "run.json", run / "run.json")
    with pytest.raises(NavmemError, match="written by another run"):
        evaluate(other, run, _config("walker"), backend=BACKEND)


def test_missing_checkpoint_is_refused_before_anything_is_written(episodes_file, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(NavmemError, match=r"--checkpoint .*nope: no such file or directory"):
        evaluate(episodes_file, out, _config(AgentSpec("walker", str(tmp_path / "nope"))), backend=BACKEND)
    assert not out.exists()


@pytest.mark.parametrize(
    "spec, message",
    [
        (AgentSpec("greedy"), r"unknown agent 'greedy'; choose one of: random, oracle, frontier, frontier-memory, frontier-random, astra, "
                                r"hiermem, remote \(vlm is an alias of astra\)"),
        (AgentSpec("random", "ckpt"), "agent 'random' takes no checkpoint"),
        (AgentSpec("oracle", None, {"x": "1"}), r"agent 'oracle': --set x=1: unknown key \(valid keys: none\)"),
        (AgentSpec("random", None, {"p_stop": "abc"}), "--set p_stop=abc: expected a finite number, got 'abc'"),
        (AgentSpec("random", None, {"p_stop": "nan"}), "p_stop=nan: expected a finite number"),
        (AgentSpec("frontier", None, {"stop_distance": "1e400"}), "expected a finite number"),
        (AgentSpec("frontier", None, {"bogus": "1"}), "valid keys: .*goal_search.*stop_distance"),
        (AgentSpec("frontier", None, {"memory": "all"}), "memory must be one of none, map, objects"),
        (AgentSpec("frontier-random", None, {"frontier_choice": "best"}), "frontier_choice must be one of nearest"),
        (AgentSpec("frontier", None, {"stuck_window": "2.5"}), "stuck_window=2.5: expected an integer, got '2.5'"),
        (AgentSpec("vlm", None, {"planner_typo": "map"}), "agent 'vlm': .*did you mean planner.*decide_every.*rate"),
        (AgentSpec("vlm", None, {"instruction_in_prefix": "maybe"}), "instruction_in_prefix=maybe: expected a boolean"),
    ],
    ids=["unknown-agent", "baseline-checkpoint", "oracle-option", "not-a-number", "nan", "overflow",
         "frontier-unknown", "frontier-memory-mode", "frontier-choice", "float-for-int", "vlm-unknown", "bad-bool"],
)
def test_check_spec_refuses(spec, message):
    with pytest.raises(NavmemError, match=message):
        check_spec(spec)


def test_options_reach_the_agent():
    agent = build_agent(AgentSpec("frontier", None, {"stop_distance": "0.5", "stuck_window": "4"}), None, 0)
    assert agent.config.stop_distance == 0.5 and agent.config.stuck_window == 4
    assert build_agent(AgentSpec("random", None, {"p_stop": "1"}), None, 0).p_stop == 1.0


def test_hiermem_without_its_module_says_so(monkeypatch):
    monkeypatch.setitem(sys.modules, "navmem.agents.hiermem", None)  # import of it now fails
    with pytest.raises(NavmemError, match="module navmem.agents.hiermem is missing"):
        check_spec(AgentSpec("hiermem"))


def test_eval_cli_evaluates_a_saved_tiny_navigator_and_refuses_another_checkpoint(tmp_path, capsys):
    pytest.importorskip("navmem.sim.embedded")
    tiny = pytest.importorskip("navmem.models.tiny")
    from real_episodes import sample_real_episodes

    from navmem.cli.main import main
    from navmem.models.processor import NavProcessor

    ckpt = tmp_path / "navigator"
    # The current models code saves a navigator checkpoint directory (navigator.json, vlm/, compressor).
    tiny.tiny_navigator(rate=4, seed=1).save_pretrained(ckpt, NavProcessor(tiny.tiny_tokenizer()))
    episodes = tmp_path / "episodes.json.gz"
    save_episodes(episodes, sample_real_episodes(1, 0))
    out = tmp_path / "run"
    argv = ["eval", "--agent", "vlm", "--checkpoint", str(ckpt), "--set", "decide_every=3",
            "--set", "max_new_tokens=4", "--episodes", str(episodes), "--out", str(out), "--size", "96", "--max-steps", "5",
            "--report-samples", "0"]
    assert main(argv) == 0
    headline = json.loads(capsys.readouterr().out)
    assert headline["num_episodes"] == 1
    run = json.loads((out / "run.json").read_text())
    assert (run["agent"], run["checkpoint"]) == ("vlm", str(ckpt))
    assert run["options"] == {"decide_every": "3", "max_new_tokens": "4"}
    assert run["checkpoint_sha256"] == checkpoint_sha256(ckpt)
    steps = json.loads((out / "results.jsonl").read_text())["steps"]
    assert 1 <= steps <= 5

    other = shutil.copytree(ckpt, tmp_path / "navigator_b")
    before = sorted(p.name for p in out.iterdir())
    assert main([*argv[:3], "--checkpoint", str(other), *argv[5:]]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"checkpoint: {ckpt} != {other}" in err[0]
    assert sorted(p.name for p in out.iterdir()) == before


def test_astra_and_its_alias_vlm_evaluate_alike_and_run_json_keeps_the_name_given(tmp_path, capsys):
    """`--agent vlm` is `--agent astra` (the tiny random navigator here); each run records the name it was given."""
    from real_episodes import sample_real_episodes

    from navmem.cli.main import main

    episodes = tmp_path / "episodes.json.gz"
    save_episodes(episodes, sample_real_episodes(1, 0))
    results = {}
    for name in ("astra", "vlm"):
        out = tmp_path / name
        argv = ["eval", "--agent", name, "--set", "rate=4", "--set", "max_new_tokens=4", "--episodes", str(episodes),
                "--out", str(out), "--size", "32", "--max-steps", "4", "--report-samples", "0"]
        assert main(argv) == 0, capsys.readouterr().err
        assert json.loads((out / "run.json").read_text())["agent"] == name
        record = json.loads((out / "results.jsonl").read_text())
        results[name] = {k: v for k, v in record.items() if k != "run_key"}
    capsys.readouterr()
    assert results["astra"] == results["vlm"]
