"""The Ray backend of `navmem.workers` (the optional `navmem[ray]` extra, imported only for `--ray`).

One actor per worker, each holding one simulator, fed one task at a time by the same scheduler
and under the same retry rules as the local processes: an actor that dies (its process killed,
its node lost) is replaced and its task retried; `ray="auto"` starts a private local instance
(shut down at the end), an address joins a running cluster. Results return to the driver, so
actors on other machines need no shared filesystem.
"""

from __future__ import annotations

import pickle
import sys
from typing import Any

from navmem.errors import NavmemError
from navmem.sim.base import SimulatorFactory
from navmem.workers.job import RAY_AUTO, EngineConfig, Task, TaskFn
from navmem.workers.local import WorkerState
from navmem.workers.scheduling import Collector, Scheduler


class _RayWorker:
    """The body of one Ray actor: a `WorkerState` built from pickled bytes.

    The factory and task function travel as bytes and are unpickled after the driver's sys.path
    is added, so test doubles and scripts importable in the driver import in the actor too.
    """

    def __init__(self, blob: bytes, sys_path: list[str]) -> None:
        for entry in reversed(sys_path):
            if entry not in sys.path:
                sys.path.insert(0, entry)
        factory, fn = pickle.loads(blob)
        self.state = WorkerState(factory, fn)

    def run(self, scene_id: str, payload: Any) -> tuple[str, Any]:
        """One task (see `WorkerState.call`)."""
        return self.state.call(scene_id, payload)


def ray_module() -> Any:
    """The `ray` package; NavmemError with the install line when it is missing."""
    try:
        import ray
    except ImportError:
        raise NavmemError("--ray needs the Ray extra: pip install 'navmem[ray]'") from None
    return ray


def _connect_ray(engine: EngineConfig) -> bool:
    """Connect to Ray as `engine.ray` asks unless already connected; True when this call started it."""
    ray = ray_module()
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "logging_level": "ERROR", "configure_logging": True}
    try:
        if engine.ray == RAY_AUTO:
            # address="local" always starts a fresh instance, never a stale one left by a killed run.
            ray.init(address="local", num_cpus=engine.workers, **kwargs)
        else:
            ray.init(address=engine.ray, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise NavmemError(f"--ray {engine.ray}: cannot connect to a Ray cluster ({str(exc).splitlines()[0]})") from None
    return True


def run_ray(tasks: list[Task], fn: TaskFn, factory: SimulatorFactory, engine: EngineConfig,
            collector: Collector, scheduler: Scheduler) -> None:
    """One actor per worker, each fed one task at a time; a dead actor is replaced by a new one."""
    ray = ray_module()
    started = _connect_ray(engine)
    try:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        n = max(1, min(engine.workers, len(tasks), cpus))  # actors beyond the CPUs would never start
        actor_class = ray.remote(num_cpus=1, max_restarts=0)(_RayWorker)
        blob = pickle.dumps((factory, fn))
        sys_path = [p for p in sys.path if p]
        actors: list[Any] = [actor_class.remote(blob, sys_path) for _ in range(n)]
        scenes: list[str | None] = [None] * n
        in_flight: dict[Any, tuple[int, int]] = {}  # object ref -> (actor slot, task index)

        def assign(k: int) -> None:
            index = scheduler.next_for(scenes[k], tasks)
            if index is None:
                return
            task = tasks[index]
            scenes[k] = task.scene_id
            scheduler.start(task.scene_id)
            in_flight[actors[k].run.remote(task.scene_id, task.payload)] = (k, index)

        try:
            for k in range(n):
                assign(k)
            while not collector.done:
                if not in_flight:
                    raise RuntimeError("worker engine: tasks left but no actor busy")  # a scheduler bug
                ready, _ = ray.wait(list(in_flight), num_returns=1)
                ref = ready[0]
                k, index = in_flight.pop(ref)
                scheduler.stop(tasks[index].scene_id)
                try:
                    status, value = ray.get(ref)
                except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError,
                        ray.exceptions.ObjectLostError) as exc:
                    status, value = "died", type(exc).__name__
                if status == "died":
                    collector.fail(index, f"its Ray worker died ({value})")
                    scheduler.retry(index, tasks)
                    ray.kill(actors[k], no_restart=True)
                    actors[k], scenes[k] = actor_class.remote(blob, sys_path), None
                elif not collector.result(index, status, value):
                    scheduler.retry(index, tasks)
                busy = {slot for slot, _ in in_flight.values()}
                for j in range(n):  # the freed actor, and any idle one a retried task can use
                    if j not in busy and not collector.done:
                        assign(j)
        finally:
            for actor in actors:
                ray.kill(actor, no_restart=True)
    finally:
        if started:
            ray.shutdown()
