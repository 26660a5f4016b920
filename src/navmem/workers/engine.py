"""The worker engine's entry points: run a job's tasks on the chosen backend, or check that backend first."""

from __future__ import annotations

from collections.abc import Sequence

from navmem.errors import NavmemError
from navmem.sim.base import SimulatorFactory
from navmem.workers.job import RAY_AUTO, EngineConfig, OnResult, Task, TaskFn
from navmem.workers.local import run_inline, run_local
from navmem.workers.scheduling import Collector, Scheduler


def run_tasks(
    tasks: Sequence[Task],
    fn: TaskFn,
    sim_factory: SimulatorFactory,
    engine: EngineConfig = EngineConfig(),
    on_result: OnResult = lambda task, result: True,
    ordered: bool = False,
) -> None:
    """Run every task (see the module docstring); `on_result(task, result)` runs here, in the driver.

    `fn` and `sim_factory` must pickle (module-level functions or partials of them). Returns when
    every task has a result or `on_result` returned False.
    """
    tasks = list(tasks)
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise NavmemError("task names must be unique in a job")
    if not tasks:
        return
    collector = Collector(tasks, on_result, ordered)
    if engine.ray is not None:
        from navmem.workers.ray_backend import run_ray

        run_ray(tasks, fn, sim_factory, engine, collector, Scheduler(tasks, ordered))
    elif engine.workers == 1:
        run_inline(tasks, fn, sim_factory, collector)
    else:
        run_local(tasks, fn, sim_factory, engine.workers, collector, Scheduler(tasks, ordered))


def check_engine(engine: EngineConfig, timeout_s: float = 10.0) -> None:
    """Refuse, before anything is written, a Ray backend that is not installed or not reachable.

    An unreachable address would otherwise have Ray retry its connection for minutes.
    """
    if engine.ray is None:
        return
    from navmem.workers.ray_backend import ray_module

    ray_module()
    if engine.ray == RAY_AUTO:
        return
    address = engine.ray.removeprefix("ray://")
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise NavmemError(f"--ray {engine.ray!r}: expected 'auto' or HOST:PORT of a Ray cluster")
    import socket

    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except (OSError, ValueError, OverflowError) as exc:
        raise NavmemError(f"--ray {engine.ray}: no Ray cluster answers there ({exc})") from None
