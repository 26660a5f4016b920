"""The resumable, parallel evaluation runner behind `navmem eval`.

A run directory holds:

- `run.json`: what makes results comparable (agent spec with its checkpoint's content hash, seed,
  step budget, sensor config, sha256 of the episode list; see `navmem.eval.config`), written once,
  before any result. A rerun with a different one is refused, naming what differs.
- `results.jsonl`: one line per finished episode, appended by the parent process only (workers
  send records over a queue), flushed and fsynced per line. On resume, finished episode ids are
  skipped and a torn last line (a kill mid-write) is cut off before appending, so a killed run
  loses only its in-flight episodes and never counts one twice. Every line carries the run key
  (a short hash of run.json's compared fields): lines of another run are refused, never reported.
- `metrics.json` and `report.md`: written atomically once every episode has a result, from the
  results sorted by episode id, so they are identical for any number of workers.

Determinism: each episode's agent is built afresh with a seed derived from (run seed, episode id),
so an episode's result does not depend on which worker ran it or what ran before.
Workers (spawn context) each hold one simulator and take whole houses at a time, so a house loads
once per worker; a house is split only when there are fewer houses than workers.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import queue
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from navmem import __version__
from navmem.errors import NavmemError
from navmem.eval.backend import Backend, default_backend
from navmem.eval.config import RUN_KEY_FIELD, EvalConfig, run_config_record  # callers import EvalConfig from here too
from navmem.eval.rollout import run_episode
from navmem.eval.runfiles import (
    RESULTS_NAME,
    RUN_CONFIG_NAME,
    append_record,
    atomic_write_text,
    check_run_config,
    read_results,
    run_lock,
)
from navmem.tasks.episode import Episode, episodes_to_bytes, load_episodes
from navmem.tasks.metrics import BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, EpisodeResult, aggregate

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


def group_by_house(episodes: Sequence[Episode], workers: int) -> list[list[Episode]]:
    """Work units: one per house (largest first), split only when houses are fewer than workers."""
    houses: dict[str, list[Episode]] = {}
    for e in sorted(episodes, key=lambda e: e.episode_id):
        houses.setdefault(e.scene_id, []).append(e)
    groups = sorted(houses.values(), key=lambda g: (-len(g), g[0].scene_id))
    while len(groups) < workers and len(groups[0]) > 1:
        big = groups.pop(0)
        half = (len(big) + 1) // 2
        groups.extend([big[:half], big[half:]])
        groups.sort(key=lambda g: (-len(g), g[0].episode_id))
    return groups


def _evaluate_one(backend: Backend, sim: Any, config: EvalConfig, episode: Episode) -> dict[str, Any]:
    """One episode with a freshly seeded agent, as a results.jsonl record."""
    agent = backend.agent_factory(config.agent, sim, episode_seed(config.seed, episode.episode_id))
    return run_episode(sim, agent, episode, max_steps=config.max_steps).to_record()


def _worker_main(backend: Backend, config: EvalConfig, tasks: Any, results: Any, parent_pid: int) -> None:
    """A worker: one simulator, houses from `tasks` until the None sentinel; records to `results`."""
    sim = None
    try:
        sim = backend.sim_factory(config.sim)
        while True:
            group = tasks.get()
            if group is None:
                break
            for episode in group:
                if os.getppid() != parent_pid:
                    return  # the parent was killed: stop instead of computing results nobody records
                results.put(("result", _evaluate_one(backend, sim, config, episode)))
        results.put(("done", None))
    except NavmemError as exc:
        results.put(("error", f"{exc}"))
    except BaseException:  # noqa: BLE001 - forwarded to the parent with its traceback
        results.put(("crash", traceback.format_exc()))
    finally:
        if sim is not None:
            sim.close()


def _run_serial(
    backend: Backend, config: EvalConfig, groups: list[list[Episode]], write: Callable[[dict[str, Any]], bool]
) -> None:
    """One simulator in this process (no spawn cost); same results as any worker count."""
    sim = backend.sim_factory(config.sim)
    try:
        for group in groups:
            for episode in group:
                if not write(_evaluate_one(backend, sim, config, episode)):
                    return
    finally:
        sim.close()


def _run_parallel(
    backend: Backend,
    config: EvalConfig,
    groups: list[list[Episode]],
    workers: int,
    write: Callable[[dict[str, Any]], bool],
) -> None:
    """Spawned workers pull house groups from a queue; only this process writes results."""
    ctx = mp.get_context("spawn")
    tasks = ctx.Queue()
    results = ctx.Queue()
    for group in groups:
        tasks.put(group)
    n = min(workers, len(groups))
    for _ in range(n):
        tasks.put(None)
    procs = [
        ctx.Process(target=_worker_main, args=(backend, config, tasks, results, os.getpid()), daemon=True)
        for _ in range(n)
    ]
    for p in procs:
        p.start()
    done = 0
    try:
        while done < n:
            try:
                kind, payload = results.get(timeout=1.0)
            except queue.Empty:
                dead = [p for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    raise NavmemError(f"an evaluation worker died (exit code {dead[0].exitcode})") from None
                continue
            if kind == "result":
                if not write(payload):
                    return
            elif kind == "done":
                done += 1
            elif kind == "error":
                raise NavmemError(str(payload))
            else:  # a bug in a worker: keep its traceback (not a one-line bad-input error)
                raise RuntimeError(f"an evaluation worker crashed:\n{payload}")
    finally:
        for p in procs:
            if p.is_alive() and done < n:
                p.terminate()
            p.join(timeout=10)
        # Unread groups may stay buffered when we stop early; do not block exit flushing them.
        tasks.cancel_join_thread()
        results.cancel_join_thread()


def _validate(config: EvalConfig, backend: Backend, workers: int, report_samples: int) -> None:
    if config.agent.name not in backend.agent_names:
        raise NavmemError(f"unknown agent {config.agent.name!r}; choose one of {', '.join(backend.agent_names)}")
    if backend.spec_check is not None:
        backend.spec_check(config.agent)
    if workers < 1:
        raise NavmemError(f"--workers must be at least 1, got {workers}")
    if config.max_steps < 1:
        raise NavmemError(f"--max-steps must be at least 1, got {config.max_steps}")
    if report_samples < 0:
        raise NavmemError(f"--report-samples must be >= 0, got {report_samples}")


def evaluate(
    episodes_path: str | Path,
    out_dir: str | Path,
    config: EvalConfig,
    workers: int = 1,
    report_samples: int = 4,
    backend: Backend | None = None,
    log: Callable[[str], None] | None = None,
    stop_after: int | None = None,
) -> dict[str, Any] | None:
    """Evaluate the agent of `config.agent` on every episode of `episodes_path` into `out_dir`; returns metrics.

    Resumes a run already in `out_dir` (same config and episodes), skipping finished episodes.
    `stop_after` ends the invocation after that many new results (a time-sliced run; rerun to
    continue); metrics and report are written only once every episode has a result, and None is
    returned before that. Bad input raises NavmemError before anything is written.
    """
    backend = backend or default_backend()
    out = Path(out_dir)
    episodes = load_episodes(episodes_path)
    if not episodes:
        raise NavmemError(f"{episodes_path}: the episode list is empty")
    _validate(config, backend, workers, report_samples)
    if backend.episode_check is not None:
        backend.episode_check(episodes, config.sim)
    if out.exists() and not out.is_dir():
        raise NavmemError(f"{out}: exists and is not a directory")

    run_config = run_config_record(config, episodes_sha256(episodes), len(episodes))
    by_id = {e.episode_id: e for e in episodes}
    # Check everything that can be wrong with an existing run before writing anything.
    check_run_config(out, run_config)
    key = run_config[RUN_KEY_FIELD]
    read_results(out / RESULTS_NAME, known_ids=set(by_id), repair=False, run_key=key)

    out.mkdir(parents=True, exist_ok=True)
    with run_lock(out):
        if not (out / RUN_CONFIG_NAME).exists():
            atomic_write_text(out / RUN_CONFIG_NAME, json.dumps(run_config, indent=2, sort_keys=True) + "\n")
        _record_pending(out, episodes, backend, config, key, workers, log, stop_after)
        records = read_results(out / RESULTS_NAME, known_ids=set(by_id), repair=False, run_key=key)
        if len(records) < len(by_id):
            if log:
                log(f"stopped with {len(records)}/{len(by_id)} episodes done; rerun the same command to continue")
            return None
        results = [EpisodeResult.from_record(records[i], source=f"{out / RESULTS_NAME}: {i}") for i in sorted(records)]
        metrics = metrics_summary(results, run_config)
        atomic_write_text(out / METRICS_NAME, json.dumps(metrics, indent=2, sort_keys=True) + "\n")

        from navmem.eval.report import write_report  # imported late: it pulls in image code

        write_report(out, results, metrics, by_id, backend, config, samples=report_samples)
    return metrics


def _record_pending(
    out: Path,
    episodes: Sequence[Episode],
    backend: Backend,
    config: EvalConfig,
    key: str,
    workers: int,
    log: Callable[[str], None] | None,
    stop_after: int | None,
) -> None:
    """Append a result line for every episode not yet in results.jsonl (at most `stop_after`)."""
    finished = read_results(out / RESULTS_NAME, known_ids={e.episode_id for e in episodes}, repair=True, run_key=key)
    pending = [e for e in episodes if e.episode_id not in finished]
    if log:
        log(f"{len(finished)} of {len(episodes)} episodes already done; running {len(pending)} with {workers} worker(s)")
    if not pending or stop_after == 0:
        return
    with open(out / RESULTS_NAME, "a", encoding="utf-8") as fh:
        written = 0

        def write(record: dict[str, Any]) -> bool:
            nonlocal written
            append_record(fh, {**record, RUN_KEY_FIELD: key})
            written += 1
            total = len(finished) + written
            if log and (total % 10 == 0 or total == len(episodes)):
                log(f"{total}/{len(episodes)} episodes")
            return stop_after is None or written < stop_after

        groups = group_by_house(pending, workers)
        if workers == 1:
            _run_serial(backend, config, groups, write)
        else:
            _run_parallel(backend, config, groups, workers, write)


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
        "navmem_version": __version__,
    }
    if "subgoal_success" in agg:
        out["subgoal_success"] = [s["mean"] for s in agg["subgoal_success"]]
        out["subgoal_success_ci95"] = [s["ci95"] for s in agg["subgoal_success"]]
        out["num_chain_episodes"] = agg["num_chain_episodes"]
    return out
