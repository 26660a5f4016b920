"""Sharded, resumable, multi-process dataset generation: `generate_dataset`.

A job is (pipeline, config, house seeds, output directory). Each house is one shard, produced by
the pipeline's ``generate_shard(house_seed, config, sim) -> Shard`` and written by
`navmem.data.store.write_shard` (temporary directory, then rename). The driver:

1. takes an exclusive lock on ``OUT/.lock`` (one writer per dataset; the lock dies with its process);
2. writes ``meta/generation.json`` on the first run, and on a rerun checks that it describes the
   same job (a different config into the same directory is refused, never mixed);
3. deletes the half-written shards a killed run left behind, skips every finished shard;
4. runs the remaining houses over `workers` spawned processes, each holding one EmbeddedSimulator
   (spawn, not fork: the GL context and torch threads do not survive a fork; a worker that dies
   raises BrokenProcessPool rather than hanging the driver). Workers ask the
   kernel to kill them when the driver dies (``PR_SET_PDEATHSIG``), so a ``kill -9`` of the
   driver leaves no orphan finishing a shard behind the next run's back;
5. finalises: ``meta/episodes.parquet`` then ``meta/info.json``, last.

Because every shard depends only on (house seed, config) and the manifest holds no timings, a killed
and resumed run yields the same dataset as an uninterrupted one. Pipelines are found through the plain
`PIPELINES` table (name -> module, config class), imported only when used.
"""

from __future__ import annotations

import dataclasses
import importlib
import multiprocessing
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navmem.data import store
from navmem.data.shard import Shard
from navmem.errors import NavmemError
from navmem.scene.house import scene_id_for_seed
from navmem.sim.base import SimConfig

# pipeline name -> (module, config class); each module defines generate_shard(house_seed, config, sim).
PIPELINES: dict[str, tuple[str, str]] = {
    "vlmb": ("navmem.data.vlmb", "VlmbConfig"),
    "frontier": ("navmem.data.frontier", "FrontierConfig"),
    "lifelong": ("navmem.data.lifelong", "LifelongConfig"),
}


@dataclass(frozen=True)
class PipelineSpec:
    """A pipeline: its name, its shard function and its dataclass config type."""

    name: str
    generate_shard: Callable[[int, Any, Any], Shard]
    config_class: type


def resolve_pipeline(name: str) -> PipelineSpec:
    """The pipeline called `name`, imported now; NavmemError for an unknown or missing one."""
    if name not in PIPELINES:
        raise NavmemError(f"unknown pipeline {name!r}; choose one of: {', '.join(PIPELINES)}")
    module_name, class_name = PIPELINES[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        raise NavmemError(f"pipeline {name!r}: module {module_name} is not available in this install") from None
    return PipelineSpec(name, getattr(module, "generate_shard"), getattr(module, class_name))


def sim_config_of(config: Any) -> SimConfig:
    """The simulator settings a pipeline config asks for.

    In order: its `sim_config()` method, a `sim` field holding a SimConfig, a `size` or `frame_size`
    field (square frames); else the defaults.
    """
    method = getattr(config, "sim_config", None)
    if callable(method):
        sim = method()
        if not isinstance(sim, SimConfig):
            raise NavmemError(f"{type(config).__name__}.sim_config() must return a SimConfig, got {sim!r}")
        return sim
    sim = getattr(config, "sim", None)
    if isinstance(sim, SimConfig):
        return sim
    for name in ("size", "frame_size"):
        size = getattr(config, name, None)
        if isinstance(size, int) and not isinstance(size, bool):
            return SimConfig(width=size, height=size)
    return SimConfig()


def config_to_json(config: Any) -> dict:
    """A dataclass config as plain JSON values (nested dataclasses become dicts)."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise NavmemError(f"a pipeline config must be a dataclass instance, got {type(config).__name__}")
    return _jsonable(dataclasses.asdict(config))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


@dataclass
class GenerationSummary:
    """What a `generate_dataset` call did and what the dataset holds."""

    out_dir: str
    pipeline: str
    houses: int
    houses_generated: int  # this run
    houses_resumed: int  # finished by an earlier run, skipped
    episodes: int
    samples: int
    frames: int
    samples_generated: int  # this run
    rejected: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    dataset_bytes: int = 0

    @property
    def samples_per_minute(self) -> float:
        """Samples generated by this run per wall-clock minute."""
        return 60.0 * self.samples_generated / self.seconds if self.seconds > 0 else 0.0

    @property
    def bytes_per_1000_samples(self) -> float:
        """Dataset size on disk per 1,000 samples."""
        return 1000.0 * self.dataset_bytes / self.samples if self.samples else 0.0

    def to_dict(self) -> dict:
        """JSON-ready figures, derived ones included."""
        return {**dataclasses.asdict(self), "samples_per_minute": self.samples_per_minute,
                "bytes_per_1000_samples": self.bytes_per_1000_samples}

    def format(self) -> str:
        """The closing summary printed by `navmem generate`."""
        why = ", ".join(f"{k}: {v}" for k, v in sorted(self.rejected.items())) or "none"
        return "\n".join([
            f"dataset {self.out_dir} ({self.pipeline}): {self.houses} houses "
            f"({self.houses_generated} generated now, {self.houses_resumed} resumed)",
            f"kept: {self.episodes} episodes, {self.samples} samples, {self.frames} frames",
            f"rejected: {sum(self.rejected.values())} ({why})",
            f"throughput: {self.samples_generated} samples in {self.seconds:.1f} s = "
            f"{self.samples_per_minute:.1f} samples/min",
            f"size: {self.dataset_bytes / 1e6:.2f} MB ({self.bytes_per_1000_samples / 1e6:.2f} MB per 1,000 samples)",
        ])


# ----------------------------------------------------------------------------- worker side
_WORKER_SIM: Any = None


def _die_with_parent() -> None:
    """Linux: have the kernel SIGKILL this process when the driver dies, so no orphan keeps writing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except OSError:
        return


def _init_worker(sim_config: SimConfig, parent_pid: int) -> None:
    global _WORKER_SIM
    _die_with_parent()
    if os.getppid() != parent_pid:  # the driver died before prctl took effect
        os._exit(1)
    from navmem.sim.embedded import EmbeddedSimulator

    _WORKER_SIM = EmbeddedSimulator(sim_config)


def _shard_task(args: tuple[PipelineSpec, Any, int, str]) -> tuple[int, dict, float]:
    """Generate and write one house; runs in a worker (or in-process for workers=1)."""
    spec, config, house_seed, out_dir = args
    start = time.perf_counter()
    sim = _WORKER_SIM
    try:
        sim.load_scene(scene_id_for_seed(house_seed))
        shard = spec.generate_shard(house_seed, config, sim)
    except NavmemError as exc:
        raise NavmemError(f"pipeline {spec.name}, house {house_seed}: {exc}") from None
    if not isinstance(shard, Shard) or shard.house_seed != house_seed:
        raise NavmemError(f"pipeline {spec.name}: generate_shard({house_seed}) must return a Shard of that "
                          f"house, got {type(shard).__name__}")
    record = store.write_shard(out_dir, shard)
    return house_seed, record, time.perf_counter() - start


# ----------------------------------------------------------------------------- driver side
def _lock(out: Path) -> Any:
    import fcntl

    handle = open(out / ".lock", "a+")  # noqa: SIM115 - held for the whole run
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise NavmemError(f"{out}: another `navmem generate` is writing this dataset (lock {out / '.lock'})") from None
    return handle


def _check_job(out: Path, job: dict) -> None:
    """Write meta/generation.json on the first run; on a rerun insist on the same job."""
    path = out / "meta" / "generation.json"
    finished = list((out / "data").glob("shard-*")) if (out / "data").is_dir() else []
    if not path.is_file() or (not finished and store.read_json(path) != job):
        # Nothing finished yet (e.g. the first try failed on a bad option): the new job may replace it.
        store.write_json_atomic(path, job)
        return
    previous = store.read_json(path)
    if previous != job:
        diff = sorted(k for k in set(previous) | set(job) if previous.get(k) != job.get(k))
        raise NavmemError(f"{path}: {out} holds a different generation job (differs in {', '.join(diff)}); "
                          "rerun with the same options to resume, or choose a new --out")


def _dir_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and not p.name.startswith("."))


def generate_dataset(
    pipeline: str | PipelineSpec,
    house_seeds: Iterable[int],
    config: Any,
    out_dir: str | Path,
    workers: int = 1,
    progress: bool = True,
) -> GenerationSummary:
    """Generate (or resume) the dataset of `pipeline` over `house_seeds` into `out_dir`.

    `workers` processes (spawned) each hold one simulator; workers=1 runs in this process.
    Returns the closing summary; the dataset is complete (meta/info.json written) when it returns.
    """
    spec = resolve_pipeline(pipeline) if isinstance(pipeline, str) else pipeline
    seeds = [int(s) for s in house_seeds]
    if not seeds:
        raise NavmemError("no house seeds to generate from")
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise NavmemError(f"house seeds must be distinct and >= 0, got {seeds[:10]}...")
    if workers < 1:
        raise NavmemError(f"workers must be >= 1, got {workers}")
    if not isinstance(config, spec.config_class):
        raise NavmemError(f"pipeline {spec.name} takes a {spec.config_class.__name__}, got {type(config).__name__}")
    seeds = sorted(seeds)
    sim_config = sim_config_of(config)
    job = {
        "pipeline": spec.name,
        "config_class": f"{spec.config_class.__module__}.{spec.config_class.__qualname__}",
        "config": config_to_json(config),
        "sim_config": config_to_json(sim_config),
        "house_seeds": seeds,
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lock = _lock(out)
    try:
        _check_job(out, job)
        store.remove_stale_temporaries(out)
        todo = [s for s in seeds if store.read_shard_record(out, s) is None]
        start = time.perf_counter()
        generated = _run_shards(spec, config, sim_config, todo, out, workers, progress)
        seconds = time.perf_counter() - start
        info = store.finalise_dataset(out, seeds, job)
    finally:
        lock.close()
    return GenerationSummary(
        out_dir=str(out), pipeline=spec.name, houses=len(seeds), houses_generated=len(todo),
        houses_resumed=len(seeds) - len(todo), episodes=info["counts"]["episodes"],
        samples=info["counts"]["samples"], frames=info["counts"]["frames"],
        samples_generated=sum(r["samples"] for r in generated.values()), rejected=info["rejected"],
        seconds=seconds, dataset_bytes=_dir_bytes(out),
    )


def _run_shards(spec: PipelineSpec, config: Any, sim_config: SimConfig, todo: list[int], out: Path,
                workers: int, progress: bool) -> dict[int, dict]:
    """Generate the unfinished houses; returns their shard records."""
    from tqdm import tqdm

    records: dict[int, dict] = {}
    if not todo:
        return records
    bar = tqdm(total=len(todo), unit="house", desc=f"generate {spec.name}", disable=not progress,
               file=sys.stderr)
    tasks = [(spec, config, seed, str(out)) for seed in todo]
    totals: Counter[str] = Counter()

    def done(seed: int, record: dict) -> None:
        records[seed] = record
        totals["samples"] += record["samples"]
        totals["rejected"] += sum(record["rejected"].values())
        bar.update(1)
        bar.set_postfix(samples=totals["samples"], rejected=totals["rejected"])

    try:
        if workers == 1:
            global _WORKER_SIM
            from navmem.sim.embedded import EmbeddedSimulator

            _WORKER_SIM = EmbeddedSimulator(sim_config)
            try:
                for task in tasks:
                    seed, record, _ = _shard_task(task)
                    done(seed, record)
            finally:
                _WORKER_SIM.close()
                _WORKER_SIM = None
        else:
            # An executor, not multiprocessing.Pool: a worker that dies (OOM-killed) raises
            # BrokenProcessPool here instead of hanging the driver forever.
            with ProcessPoolExecutor(min(workers, len(tasks)), mp_context=multiprocessing.get_context("spawn"),
                                     initializer=_init_worker, initargs=(sim_config, os.getpid())) as pool:
                futures = [pool.submit(_shard_task, task) for task in tasks]
                try:
                    for future in as_completed(futures):
                        seed, record, _ = future.result()
                        done(seed, record)
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
    finally:
        bar.close()
    return records
