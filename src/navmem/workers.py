"""One scene-sharded worker engine for evaluation and generation: local processes or Ray.

A job is a list of `Task`s (a name, the scene it runs in, a picklable payload) and one task
function `fn(sim, payload) -> result`. Each worker builds one simulator from a picklable
`SimulatorFactory` (on its first task), and before each task calls `sim.load_scene(task.scene_id)`;
a scene loads once per worker because workers keep to one scene while it has tasks left (see
`_Scheduler`). Only the driver (the calling process) sees results, through `on_result`, so only
the driver writes files: workers on other machines need no shared filesystem.

Backends (`EngineConfig`):

- local (default): `workers` spawned processes (spawn, not fork: GL contexts and torch threads
  do not survive a fork). With one worker the tasks run in this process (no spawn cost).
  Workers ask the kernel to kill them when the driver dies (PR_SET_PDEATHSIG), so a kill -9 of
  the driver leaves no orphan behind the next run's back.
- Ray (`navmem.workers_ray`, the optional `navmem[ray]` extra; `ray="auto"` starts a local
  instance, `ray="ADDRESS"` joins a cluster): one actor per worker, the same scheduler and the
  same retry rules.

Failures: a task whose worker dies (OOM-kill, segfault, a lost Ray node) or that raises an
unexpected exception is run again, on a fresh worker when it died; a task that fails twice
raises `TaskFailedError` naming it. A `NavmemError` from a task is bad input: it is re-raised
at once, never retried.

Determinism: results must depend only on (task, payload), never on the worker or on what ran
before, and with `ordered=True` `on_result` sees them in task order whatever finishes first (a
result that arrives early waits for those before it). So outputs are the same bytes for any worker
count and either backend, and a killed driver rerun over the unfinished tasks continues the same
sequence.
"""

from __future__ import annotations

import os
import pickle
import sys
import traceback
from collections import OrderedDict, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from navmem.errors import NavmemError
from navmem.sim.base import SimulatorFactory

MAX_ATTEMPTS = 2  # a task is tried at most twice: once, and once more after a death or a crash
RAY_AUTO = "auto"

TaskFn = Callable[[Any, Any], Any]  # (simulator with the task's scene loaded, payload) -> result
OnResult = Callable[["Task", Any], bool]  # False stops the job early


@dataclass(frozen=True)
class Task:
    """One unit of work: `name` is unique in its job and is what failures are reported by."""

    name: str
    scene_id: str
    payload: Any = None


@dataclass(frozen=True)
class EngineConfig:
    """How to run a job: the worker count and the backend (`ray`: None, "auto" or an address)."""

    workers: int = 1
    ray: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise NavmemError(f"--workers must be an integer >= 1, got {self.workers!r}")
        if self.workers > 1024:
            raise NavmemError(f"--workers {self.workers} is more than 1024 workers; use fewer")
        if self.ray is not None and (not isinstance(self.ray, str) or not self.ray.strip()):
            raise NavmemError(f"--ray must be 'auto' or a cluster address such as 10.0.0.1:6379, got {self.ray!r}")


class TaskFailedError(RuntimeError):
    """A task failed on both of its attempts (a bug or a worker that keeps dying), named in the message."""

    def __init__(self, task: str, reason: str) -> None:
        super().__init__(f"task {task!r} failed {MAX_ATTEMPTS} times; last failure: {reason}")
        self.task = task
        self.reason = reason


# ----------------------------------------------------------------------------- worker side
class _WorkerState:
    """A worker's simulator, built on the first task so a factory error is reported by task."""

    def __init__(self, factory: SimulatorFactory, fn: TaskFn) -> None:
        self.factory = factory
        self.fn = fn
        self.sim: Any = None

    def call(self, scene_id: str, payload: Any) -> tuple[str, Any]:
        """("ok", result), ("bad", one-line message) for a NavmemError, or ("error", traceback)."""
        try:
            if self.sim is None:
                self.sim = self.factory()
            self.sim.load_scene(scene_id)
            return "ok", self.fn(self.sim, payload)
        except NavmemError as exc:
            return "bad", str(exc)
        except Exception:  # noqa: BLE001 - a bug: the driver retries it, then reports the traceback
            return "error", traceback.format_exc()

    def close(self) -> None:
        """Release the simulator (safe to call twice)."""
        if self.sim is not None:
            self.sim.close()
            self.sim = None


def _die_with_parent(parent_pid: int) -> None:
    """Linux: have the kernel SIGKILL this process when the driver dies, so no orphan keeps working."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except OSError:
            pass
    if os.getppid() != parent_pid:  # the driver died before prctl took effect
        os._exit(1)


def _share_cores(workers: int) -> None:
    """Give this worker its share of the cores for torch's intra-op threads (at least one).

    Each process's torch defaults to one thread per core, so N workers would run N x cores threads;
    on a busy core OpenMP's threads spin at every barrier, and a 2-worker evaluation of a torch
    policy on 2 cores ran several times slower than with one thread each.
    """
    threads = max(1, (os.cpu_count() or 1) // max(1, workers))
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))  # for a torch imported later
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)


def _local_worker(conn: Any, factory: SimulatorFactory, fn: TaskFn, parent_pid: int, workers: int = 1) -> None:
    """A spawned worker: (index, scene, payload) messages in, (index, status, value) out, None ends."""
    _die_with_parent(parent_pid)
    _share_cores(workers)
    state = _WorkerState(factory, fn)
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                return  # the driver went away
            if message is None:
                return
            index, scene_id, payload = message
            status, value = state.call(scene_id, payload)
            try:
                conn.send((index, status, value))
            except (pickle.PicklingError, TypeError, AttributeError):
                conn.send((index, "error", traceback.format_exc()))
    except KeyboardInterrupt:
        return  # Ctrl-C reaches the whole process group; the driver reports it
    finally:
        state.close()


# ----------------------------------------------------------------------------- scheduling
class _Scheduler:
    """Which task a free worker runs next: more of its current scene, else an untouched scene.

    A scene is split between workers only when every scene with work left is already being worked
    on (fewer scenes than workers), so each scene's simulator setup is paid about once.
    """

    def __init__(self, tasks: Sequence[Task], ordered: bool = False) -> None:
        self.ordered = ordered
        self.pending: OrderedDict[str, deque[int]] = OrderedDict()
        for i, task in enumerate(tasks):
            self.pending.setdefault(task.scene_id, deque()).append(i)
        self.working: dict[str, int] = {}  # scene -> workers on it

    def next_for(self, current_scene: str | None, tasks: Sequence[Task]) -> int | None:
        """The task index for a worker last on `current_scene`, or None when nothing is left."""
        scene = current_scene if current_scene in self.pending else None
        if scene is None:
            candidates = [s for s in self.pending if not self.working.get(s)] or list(self.pending)
            if not candidates:
                return None
            if self.ordered:
                # Results are delivered in task order: start the earliest scene, so the delivered
                # prefix grows (and a killed run loses little) instead of waiting for the end.
                scene = candidates[0]
            else:
                # The most work left first balances the load; ties go to the earliest scene.
                scene = max(candidates, key=lambda s: len(self.pending[s]))
        queue = self.pending[scene]
        index = queue.popleft()
        if not queue:
            del self.pending[scene]
        return index

    def start(self, scene: str) -> None:
        self.working[scene] = self.working.get(scene, 0) + 1

    def stop(self, scene: str) -> None:
        self.working[scene] -= 1

    def retry(self, index: int, tasks: Sequence[Task]) -> None:
        """Put a failed task back at the front of its scene."""
        scene = tasks[index].scene_id
        if scene in self.pending:
            self.pending[scene].appendleft(index)
        else:
            self.pending[scene] = deque([index])
            self.pending.move_to_end(scene, last=False)


class _Collector:
    """Attempt counts, failures and (for ordered jobs) the results waiting for earlier ones."""

    def __init__(self, tasks: Sequence[Task], on_result: OnResult, ordered: bool) -> None:
        self.tasks = tasks
        self.on_result = on_result
        self.ordered = ordered
        self.attempts = [0] * len(tasks)
        self.waiting: dict[int, Any] = {}
        self.next_index = 0
        self.finished = 0
        self.stopped = False

    def result(self, index: int, status: str, value: Any) -> bool:
        """Handle one reply; True when the task is done (else it should be retried)."""
        task = self.tasks[index]
        if status == "bad":
            raise NavmemError(value)
        if status != "ok":
            self.fail(index, value)
            return False
        self.finished += 1
        if not self.ordered:
            self.stopped = self.stopped or not self.on_result(task, value)
            return True
        self.waiting[index] = value
        while not self.stopped and self.next_index in self.waiting:
            i = self.next_index
            self.next_index += 1
            self.stopped = not self.on_result(self.tasks[i], self.waiting.pop(i))
        return True

    def fail(self, index: int, reason: str) -> None:
        """Count a failed attempt; TaskFailedError once the task has used all its attempts."""
        self.attempts[index] += 1
        if self.attempts[index] >= MAX_ATTEMPTS:
            raise TaskFailedError(self.tasks[index].name, reason)

    @property
    def done(self) -> bool:
        return self.stopped or self.finished == len(self.tasks)


# ----------------------------------------------------------------------------- entry point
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
    collector = _Collector(tasks, on_result, ordered)
    if engine.ray is not None:
        from navmem.workers_ray import run_ray

        run_ray(tasks, fn, sim_factory, engine, collector, _Scheduler(tasks, ordered))
    elif engine.workers == 1:
        _run_inline(tasks, fn, sim_factory, collector)
    else:
        _run_local(tasks, fn, sim_factory, engine.workers, collector, _Scheduler(tasks, ordered))


def check_engine(engine: EngineConfig, timeout_s: float = 10.0) -> None:
    """Refuse, before anything is written, a Ray backend that is not installed or not reachable.

    An unreachable address would otherwise have Ray retry its connection for minutes.
    """
    if engine.ray is None:
        return
    from navmem.workers_ray import ray_module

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


def _run_inline(tasks: list[Task], fn: TaskFn, factory: SimulatorFactory, collector: _Collector) -> None:
    """All tasks in this process, in order, one simulator."""
    state = _WorkerState(factory, fn)
    try:
        for index, task in enumerate(tasks):
            while True:
                status, value = state.call(task.scene_id, task.payload)
                if collector.result(index, status, value):
                    break
            if collector.stopped:
                return
    finally:
        state.close()


@dataclass
class _Slot:
    """One local worker process and what it is doing."""

    process: Any
    conn: Any
    task: int | None = None
    scene: str | None = None


def _run_local(tasks: list[Task], fn: TaskFn, factory: SimulatorFactory, workers: int,
               collector: _Collector, scheduler: _Scheduler) -> None:
    """Spawned workers fed one task at a time over a pipe each; a dead worker is replaced."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    # Only busy workers are watched, so every death counts against a task: at most MAX_ATTEMPTS each.

    def spawn() -> _Slot:
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_local_worker, args=(child, factory, fn, os.getpid(), workers), daemon=True)
        proc.start()
        child.close()
        return _Slot(proc, parent)

    slots = [spawn() for _ in range(min(workers, len(tasks)))]

    def assign(slot: _Slot) -> None:
        index = scheduler.next_for(slot.scene, tasks)
        if index is None:
            return
        task = tasks[index]
        slot.task, slot.scene = index, task.scene_id
        scheduler.start(task.scene_id)
        slot.conn.send((index, task.scene_id, task.payload))

    def release(slot: _Slot) -> None:
        if slot.task is not None:
            scheduler.stop(tasks[slot.task].scene_id)
            slot.task = None

    try:
        for slot in slots:
            assign(slot)
        while not collector.done:
            busy = [s for s in slots if s.task is not None]
            if not busy:
                raise RuntimeError("worker engine: tasks left but no worker busy")  # a scheduler bug
            ready = set(wait([s.conn for s in busy] + [s.process.sentinel for s in busy]))
            for k, slot in enumerate(slots):
                if slot.task is None:
                    continue
                index = slot.task
                if slot.conn in ready:
                    try:
                        _, status, value = slot.conn.recv()
                    except (EOFError, OSError):
                        status = None
                    if status is not None:
                        release(slot)
                        if not collector.result(index, status, value):
                            scheduler.retry(index, tasks)
                        continue
                if slot.conn in ready or slot.process.sentinel in ready:
                    slot.process.join(timeout=5)
                    code = slot.process.exitcode
                    release(slot)
                    collector.fail(index, f"its worker process died (exit code {code})")
                    scheduler.retry(index, tasks)
                    slots[k] = spawn()
            # A retried task may wait for a worker that had nothing to do a moment ago.
            for slot in slots:
                if slot.task is None and not collector.done:
                    assign(slot)
    finally:
        for slot in slots:
            try:
                if slot.task is None and slot.process.is_alive():
                    slot.conn.send(None)
            except OSError:
                pass
        for slot in slots:
            slot.process.join(timeout=0 if slot.task is not None else 10)
            if slot.process.is_alive():
                slot.process.kill()  # mid-task after an early stop or an error: its result is not wanted
                slot.process.join(timeout=10)
            slot.conn.close()
