"""Sharded, resumable, parallel dataset generation: `generate_dataset`.

A job is (pipeline, config, scene ids, simulator factory, output directory). Each scene is one
shard, produced by the pipeline's ``generate_shard(scene_id, config, sim) -> Shard`` in a worker
of `navmem.workers` (local processes or Ray, one simulator each, built from the picklable
`SimulatorFactory`), encoded there (`store.encode_shard`) and written by this process
(`store.write_encoded_shard`: temporary directory, then rename). The driver:

1. takes an exclusive lock on ``OUT/.lock`` (one writer per dataset; the lock dies with its process);
2. writes ``meta/generation.json`` on the first run, and on a rerun checks that it describes the
   same job (a different config into the same directory is refused, never mixed);
3. deletes the half-written shards a killed run left behind, and checks every finished shard
   against its shard.json (`store.verify_shard`: each file's sha256 and row count); a shard that
   was deleted in part, emptied or altered is rebuilt, never counted as resumed;
4. runs the remaining scenes on the worker engine (workers die with the driver, so a ``kill -9``
   leaves no orphan; a worker that dies is replaced and its scene retried);
5. finalises: ``meta/episodes.parquet`` then ``meta/info.json``, last.

Because every shard depends only on (scene id, config) and the manifest holds no timings, a killed
and resumed run yields the same dataset as an uninterrupted one, for any worker count and either
backend. Pipelines are found through the plain `PIPELINES` table (name -> module, config class),
imported only when used.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import shutil
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sized
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navmem.data.store.layout import info_path, read_json, shard_dir
from navmem.data.store.manifest import finalise_dataset
from navmem.data.store.write import EncodedShard, encode_shard, remove_stale_temporaries, verify_shard, write_encoded_shard
from navmem.data.store.shard import Shard, check_scene_id
from navmem.errors import NavmemError
from navmem.files import atomic_write_json, dumps_json, file_lock
from navmem.sim.base import SimConfig, Simulator, SimulatorFactory
from navmem.workers import EngineConfig, Task, check_engine, run_tasks

MAX_SCENES = 1_000_000  # a bound checked before anything is allocated per scene

# pipeline name -> (module, config class); each module defines generate_shard(scene_id, config, sim).
PIPELINES: dict[str, tuple[str, str]] = {
    "vlmb": ("navmem.data.vlmb", "VlmbConfig"),
    "frontier": ("navmem.data.frontier", "FrontierConfig"),
    "lifelong": ("navmem.data.lifelong", "LifelongConfig"),
    "bc": ("navmem.data.imitation", "BcConfig"),
}


@dataclass(frozen=True)
class PipelineSpec:
    """A pipeline: its name, its shard function ``shard(scene_id, config, sim)`` and its config type."""

    name: str
    shard: Callable[[str, Any, Simulator], Shard]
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
    scenes: int
    scenes_generated: int  # this run (rebuilt ones included)
    scenes_resumed: int  # finished by an earlier run, verified, skipped
    scenes_rebuilt: int  # finished by an earlier run but damaged, so generated again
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
        rebuilt = f", {self.scenes_rebuilt} of them rebuilt after damage" if self.scenes_rebuilt else ""
        return "\n".join([
            f"dataset {self.out_dir} ({self.pipeline}): {self.scenes} scenes "
            f"({self.scenes_generated} generated now{rebuilt}, {self.scenes_resumed} resumed)",
            f"kept: {self.episodes} episodes, {self.samples} samples, {self.frames} frames",
            f"rejected: {sum(self.rejected.values())} ({why})",
            f"throughput: {self.samples_generated} samples in {self.seconds:.1f} s = "
            f"{self.samples_per_minute:.1f} samples/min",
            f"size: {self.dataset_bytes / 1e6:.2f} MB ({self.bytes_per_1000_samples / 1e6:.2f} MB per 1,000 samples)",
        ])


# ----------------------------------------------------------------------------- worker side
def _shard_task(spec: PipelineSpec, config: Any, sim: Simulator, scene_id: str) -> EncodedShard:
    """Generate and encode one scene's shard; runs in a worker (the engine has loaded the scene)."""
    try:
        shard = spec.shard(scene_id, config, sim)
    except NavmemError as exc:
        raise NavmemError(f"pipeline {spec.name}, scene {scene_id}: {exc}") from None
    if not isinstance(shard, Shard) or shard.scene_id != scene_id:
        raise NavmemError(f"pipeline {spec.name}: generate_shard({scene_id!r}) must return a Shard of that "
                          f"scene, got {type(shard).__name__} {getattr(shard, 'scene_id', '')!r}")
    return encode_shard(shard)


# ----------------------------------------------------------------------------- driver side
def _check_job(out: Path, job: dict) -> None:
    """Write meta/generation.json on the first run; on a rerun insist on the same job."""
    path = out / "meta" / "generation.json"
    finished = list((out / "data").glob("shard-*")) if (out / "data").is_dir() else []
    if not path.is_file() or (not finished and read_json(path) != job):
        # Nothing finished yet (e.g. the first try failed on a bad option): the new job may replace it.
        atomic_write_json(path, job)
        return
    previous = read_json(path)
    if previous != job:
        diff = sorted(k for k in set(previous) | set(job) if previous.get(k) != job.get(k))
        raise NavmemError(f"{path}: {out} holds a different generation job (differs in {', '.join(diff)}); "
                          "rerun with the same options to resume, or choose a new --out")


def _dir_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and not p.name.startswith("."))


def _scene_list(scene_ids: Iterable[str]) -> list[str]:
    """The distinct, valid scene ids, sorted; NavmemError for none, a bad one, a repeat or too many."""
    if isinstance(scene_ids, Sized) and len(scene_ids) > MAX_SCENES:  # a range: refused before it is listed
        raise NavmemError(f"{len(scene_ids)} scenes is more than {MAX_SCENES} in one dataset; split the job")
    scenes: list[str] = []
    for scene in scene_ids:
        scenes.append(check_scene_id(scene))
        if len(scenes) > MAX_SCENES:
            raise NavmemError(f"more than {MAX_SCENES} scenes in one dataset; split the job")
    if not scenes:
        raise NavmemError("no scenes to generate from")
    if len(set(scenes)) != len(scenes):
        dup = sorted(k for k, v in Counter(scenes).items() if v > 1)
        raise NavmemError(f"scene ids must be distinct, {dup[:5]} repeat")
    return sorted(scenes)


def _unfinished(out: Path, scenes: list[str], log: Callable[[str], None]) -> tuple[list[str], int]:
    """Scenes still to generate, and how many of them had a damaged shard (now deleted)."""
    todo, rebuilt = [], 0
    for scene in scenes:
        if not shard_dir(out, scene).exists():
            todo.append(scene)
            continue
        problem = verify_shard(out, scene)
        if problem is not None:
            log(f"shard of scene {scene} is damaged ({problem}); rebuilding it")
            shutil.rmtree(shard_dir(out, scene))
            todo.append(scene)
            rebuilt += 1
    return todo, rebuilt


def generate_dataset(
    pipeline: str | PipelineSpec,
    scene_ids: Iterable[str],
    config: Any,
    out_dir: str | Path,
    workers: int = 1,
    progress: bool = True,
    sim_factory: SimulatorFactory | None = None,
    ray: str | None = None,
    log: Callable[[str], None] | None = None,
) -> GenerationSummary:
    """Generate (or resume) the dataset of `pipeline` over `scene_ids` into `out_dir`.

    Each of `workers` workers (local processes, or Ray actors when `ray` is "auto" or an address)
    builds one simulator with `sim_factory` (default: the embedded simulator with the config's
    SimConfig); workers=1 runs in this process. Returns the closing summary; the dataset is
    complete (meta/info.json written) when it returns.
    """
    spec = resolve_pipeline(pipeline) if isinstance(pipeline, str) else pipeline
    engine = EngineConfig(workers=workers, ray=ray)
    check_engine(engine)
    scenes = _scene_list(scene_ids)
    if not isinstance(config, spec.config_class):
        raise NavmemError(f"pipeline {spec.name} takes a {spec.config_class.__name__}, got {type(config).__name__}")
    sim_config = sim_config_of(config)
    if sim_factory is None:
        from navmem.sim.embedded import embedded_factory

        sim_factory = embedded_factory(sim_config)
    job = {
        "pipeline": spec.name,
        "config_class": f"{spec.config_class.__module__}.{spec.config_class.__qualname__}",
        "config": config_to_json(config),
        "sim_config": config_to_json(sim_config),
        "scene_ids": scenes,
    }
    dumps_json(job, what="the generation job")  # NaN or inf in the config: refused before any file exists
    say = log or (lambda message: print(f"navmem generate: {message}", file=sys.stderr, flush=True))
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NavmemError(f"{out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NavmemError(f"{out}: cannot create the dataset directory ({exc.strerror or exc})") from None
    with file_lock(out / ".lock", f"{out}: another `navmem generate` is writing this dataset (lock {out / '.lock'})"):
        _check_job(out, job)
        remove_stale_temporaries(out)
        todo, rebuilt = _unfinished(out, scenes, say)
        if todo:  # the manifest's presence means "complete": withdraw it while shards are missing
            info_path(out).unlink(missing_ok=True)
        start = time.perf_counter()
        generated = _run_shards(spec, config, sim_factory, todo, out, engine, progress)
        seconds = time.perf_counter() - start
        info = finalise_dataset(out, scenes, job)
    return GenerationSummary(
        out_dir=str(out), pipeline=spec.name, scenes=len(scenes), scenes_generated=len(todo),
        scenes_resumed=len(scenes) - len(todo), scenes_rebuilt=rebuilt, episodes=info["counts"]["episodes"],
        samples=info["counts"]["samples"], frames=info["counts"]["frames"],
        samples_generated=sum(r["samples"] for r in generated.values()), rejected=info["rejected"],
        seconds=seconds, dataset_bytes=_dir_bytes(out),
    )


def _run_shards(spec: PipelineSpec, config: Any, sim_factory: SimulatorFactory, todo: list[str], out: Path,
                engine: EngineConfig, progress: bool) -> dict[str, dict]:
    """Generate the unfinished scenes on the worker engine; returns their shard records."""
    from tqdm import tqdm

    records: dict[str, dict] = {}
    if not todo:
        return records
    bar = tqdm(total=len(todo), unit="scene", desc=f"generate {spec.name}", disable=not progress,
               file=sys.stderr)
    totals: Counter[str] = Counter()

    def done(task: Task, encoded: EncodedShard) -> bool:
        record = write_encoded_shard(out, encoded)
        records[task.scene_id] = record
        totals["samples"] += record["samples"]
        totals["rejected"] += sum(record["rejected"].values())
        bar.update(1)
        bar.set_postfix(samples=totals["samples"], rejected=totals["rejected"])
        return True

    try:
        run_tasks([Task(scene, scene, scene) for scene in todo], functools.partial(_shard_task, spec, config),
                  sim_factory, engine, done)
    finally:
        bar.close()
    return records
