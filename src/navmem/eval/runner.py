"""The resumable, parallel evaluation runner behind `navmem eval`.

A run directory holds:

- `run.json`: what makes results comparable (agent spec with its checkpoint's content hash, seed,
  step budget, sensor config, sha256 of the episode list; see `navmem.eval.config`), written once,
  before any result. A rerun with a different one is refused, naming what differs.
- `results.jsonl`: one line per finished episode, appended by this (the driver) process only,
  flushed and fsynced per line, in the canonical order of `episode_tasks` whatever finishes
  first. On resume, finished episode ids are skipped and a torn last line (a kill mid-write) is
  cut off before appending, so a killed run loses only its in-flight episodes, never counts one
  twice, and ends with the same bytes as an uninterrupted run. Every line carries the run key
  (a short hash of run.json's compared fields): lines of another run are refused, never reported.
- `metrics.json` and `report.md`: written atomically once every episode has a result, from the
  results sorted by episode id.

Determinism: each episode's agent is built afresh with a seed derived from (run seed, episode id),
so an episode's result does not depend on which worker ran it or what ran before. Workers come
from `navmem.workers` (local processes or Ray), one simulator each, kept on one house while it
has episodes left; a worker that dies is replaced and its episode retried.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from navmem import __version__
from navmem.episode import Episode, episodes_to_bytes, load_episodes
from navmem.errors import NavmemError
from navmem.eval.backend import Backend, default_backend
from navmem.eval.config import RUN_KEY_FIELD, EvalConfig, run_config_record  # callers import EvalConfig from here too
from navmem.eval.rollout import run_episode
from navmem.eval.runfiles import (
    RESULTS_NAME,
    RUN_CONFIG_NAME,
    append_record,
    check_run_config,
    read_results,
    run_lock,
)
from navmem.files import atomic_write_json, dumps_json
from navmem.tasks.metrics import BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, EpisodeResult, aggregate
from navmem.workers import EngineConfig, Task, check_engine, run_tasks

METRICS_NAME = "metrics.json"
# run.json fields that metrics.json repeats under "agent": what was evaluated, and how
SPEC_FIELDS = ("agent", "checkpoint", "checkpoint_sha256", "options", "seed", "max_steps", "sim")


def episode_seed(seed: int, episode_id: str) -> int:
    """The agent seed of one episode: a hash of (run seed, episode id), independent of scheduling."""
    digest = hashlib.sha256(f"{seed}/{episode_id}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1  # non-negative, fits numpy's seed range


def episodes_sha256(episodes: Sequence[Episode]) -> str:
    """Hash of the canonical bytes of the episode list (independent of file compression)."""
    return hashlib.sha256(episodes_to_bytes(list(episodes))).hexdigest()


def episode_tasks(episodes: Sequence[Episode]) -> list[Task]:
    """One task per episode, in the canonical order (scene, then episode id) results are written in.

    The order depends only on the episode list, so the finished episodes of a killed run are a
    prefix of it and a resumed run appends the rest in the same order: the same bytes as one run.
    """
    ordered = sorted(episodes, key=lambda e: (e.scene_id, e.episode_id))
    return [Task(e.episode_id, e.scene_id, e) for e in ordered]


def _evaluate_one(backend: Backend, config: EvalConfig, sim: Any, episode: Episode) -> dict[str, Any]:
    """One episode with a freshly seeded agent, as a results.jsonl record (runs in a worker)."""
    agent = backend.agent_factory(config.agent, sim, episode_seed(config.seed, episode.episode_id))
    try:
        return run_episode(sim, agent, episode, max_steps=config.max_steps,
                           max_steps_per_subgoal=config.max_steps_per_subgoal).to_record()
    finally:
        close = getattr(agent, "close", None)  # an agent holding a resource (an episode open on a server) lets it go
        if callable(close):
            close()


def _validate(config: EvalConfig, backend: Backend, report_samples: int) -> None:
    if config.agent.name not in backend.agent_names:
        raise NavmemError(f"unknown agent {config.agent.name!r}; choose one of {', '.join(backend.agent_names)}")
    if backend.spec_check is not None:
        backend.spec_check(config.agent)
    if config.max_steps < 1:
        raise NavmemError(f"--max-steps must be at least 1, got {config.max_steps}")
    if config.max_steps_per_subgoal is not None and config.max_steps_per_subgoal < 1:
        raise NavmemError(f"--max-steps-per-subgoal must be at least 1, got {config.max_steps_per_subgoal}")
    if report_samples < 0:
        raise NavmemError(f"--report-samples must be >= 0, got {report_samples}")


def _with_run_defaults(config: EvalConfig, log: Callable[[str], None] | None) -> EvalConfig:
    """`config` with the options the checkpoint's run supplies (`navmem.agents.factory.with_run_defaults`)."""
    from dataclasses import replace

    from navmem.agents.factory import with_run_defaults

    spec, note = with_run_defaults(config.agent)
    if not note:
        return config
    if log is not None:
        log(note)
    return replace(config, agent=spec)


def evaluate(
    episodes_path: str | Path,
    out_dir: str | Path,
    config: EvalConfig,
    workers: int = 1,
    report_samples: int = 4,
    backend: Backend | None = None,
    log: Callable[[str], None] | None = None,
    stop_after: int | None = None,
    ray: str | None = None,
) -> dict[str, Any] | None:
    """Evaluate the agent of `config.agent` on every episode of `episodes_path` into `out_dir`; returns metrics.

    `workers` simulators run the episodes, local processes or Ray actors (`ray`: None, "auto" or a
    cluster address; see navmem.workers); the files are the same bytes either way.

    Resumes a run already in `out_dir` (same config and episodes), skipping finished episodes.
    `stop_after` ends the invocation after that many new results (a time-sliced run; rerun to
    continue); metrics and report are written only once every episode has a result, and None is
    returned before that. Bad input raises NavmemError before anything is written.
    """
    backend = backend or default_backend()
    engine = EngineConfig(workers=workers, ray=ray)
    check_engine(engine)
    out = Path(out_dir)
    episodes = load_episodes(episodes_path)
    if not episodes:
        raise NavmemError(f"{episodes_path}: the episode list is empty")
    _validate(config, backend, report_samples)
    config = _with_run_defaults(config, log)
    if backend.episode_check is not None:
        backend.episode_check(episodes, config.sim)
    if out.exists() and not out.is_dir():
        raise NavmemError(f"{out}: exists and is not a directory")

    run_config = run_config_record(config, episodes_sha256(episodes), len(episodes))
    by_id = {e.episode_id: e for e in episodes}
    # Check everything that can be wrong with an existing run before writing anything.
    dumps_json(run_config, what=RUN_CONFIG_NAME)  # NaN or inf in the config: refused before any file exists
    check_run_config(out, run_config)
    key = run_config[RUN_KEY_FIELD]
    read_results(out / RESULTS_NAME, known_ids=set(by_id), repair=False, run_key=key)

    out.mkdir(parents=True, exist_ok=True)
    with run_lock(out):
        if not (out / RUN_CONFIG_NAME).exists():
            atomic_write_json(out / RUN_CONFIG_NAME, run_config)
        _record_pending(out, episodes, backend, config, key, engine, log, stop_after)
        records = read_results(out / RESULTS_NAME, known_ids=set(by_id), repair=False, run_key=key)
        if len(records) < len(by_id):
            if log:
                log(f"stopped with {len(records)}/{len(by_id)} episodes done; rerun the same command to continue")
            return None
        results = [EpisodeResult.from_record(records[i], source=f"{out / RESULTS_NAME}: {i}") for i in sorted(records)]
        metrics = metrics_summary(results, run_config)
        atomic_write_json(out / METRICS_NAME, metrics)

        from navmem.eval.report import write_report  # imported late: it pulls in image code

        write_report(out, results, metrics, by_id, backend, config, samples=report_samples)
    return metrics


def _record_pending(
    out: Path,
    episodes: Sequence[Episode],
    backend: Backend,
    config: EvalConfig,
    key: str,
    engine: EngineConfig,
    log: Callable[[str], None] | None,
    stop_after: int | None,
) -> None:
    """Append a result line for every episode not yet in results.jsonl (at most `stop_after`)."""
    finished = read_results(out / RESULTS_NAME, known_ids={e.episode_id for e in episodes}, repair=True, run_key=key)
    pending = [e for e in episodes if e.episode_id not in finished]
    if log:
        where = f" on Ray ({engine.ray})" if engine.ray else ""
        log(f"{len(finished)} of {len(episodes)} episodes already done; running {len(pending)} with "
            f"{engine.workers} worker(s){where}")
    if not pending or stop_after == 0:
        return
    with open(out / RESULTS_NAME, "ab", buffering=0) as fh:
        written = 0

        def write(task: Task, record: dict[str, Any]) -> bool:
            nonlocal written
            append_record(fh, {**record, RUN_KEY_FIELD: key})
            written += 1
            total = len(finished) + written
            if log and (total % 10 == 0 or total == len(episodes)):
                log(f"{total}/{len(episodes)} episodes")
            return stop_after is None or written < stop_after

        run_tasks(episode_tasks(pending), functools.partial(_evaluate_one, backend, config),
                  functools.partial(backend.sim_factory, config.sim), engine, write, ordered=True)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _strict_json(value: Any) -> Any:
    """Replace non-finite floats by None so metrics.json is strict JSON (an unreachable end is inf)."""
    if isinstance(value, float):
        return _finite(value)
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict_json(v) for v in value]
    return value


def metrics_summary(results: Sequence[EpisodeResult], run_config: dict[str, Any]) -> dict[str, Any]:
    """The `metrics.json` payload: headline numbers with intervals, the full aggregate and provenance."""
    agg = aggregate(results)
    out: dict[str, Any] = {
        "num_episodes": agg["num_episodes"],
        "success_rate": agg["success"]["mean"],
        "success_rate_ci95": agg["success"]["ci95"],
        "spl": agg["spl"]["mean"],
        "spl_ci95": agg["spl"]["ci95"],
        "oracle_success_rate": agg["oracle_success"]["mean"],
        "oracle_success_rate_ci95": agg["oracle_success"]["ci95"],
        "navigation_error": _finite(agg["navigation_error"]["mean"]),
        "navigation_error_ci95": [_finite(v) for v in agg["navigation_error"]["ci95"]],
        "intervals": {
            "rates": "Wilson score, 95%",
            "continuous": f"percentile bootstrap of the mean, 95%, {BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}",
        },
        "aggregate": _strict_json(agg),
        "seed": run_config["seed"],
        "episodes_sha256": run_config["episodes_sha256"],
        "agent": {k: run_config[k] for k in SPEC_FIELDS},
        **({"max_steps_per_subgoal": run_config["max_steps_per_subgoal"]}
           if "max_steps_per_subgoal" in run_config else {}),
        "navmem_version": __version__,
    }
    if "subgoal_success" in agg:
        out["subgoal_success"] = [s["mean"] for s in agg["subgoal_success"]]
        out["subgoal_success_ci95"] = [s["ci95"] for s in agg["subgoal_success"]]
        out["num_chain_episodes"] = agg["num_chain_episodes"]
    if "answers" in agg:  # a model's answers: how many parsed
        out["answers"] = _strict_json(agg["answers"])
    if "subtasks" in agg:  # lifelong episodes: sub-task success and SPL, first visits and revisits apart
        out["subtasks"] = _strict_json(agg["subtasks"])
    return out
