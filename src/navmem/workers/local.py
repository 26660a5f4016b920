"""The local backend: tasks in this process (one worker), or in spawned processes fed over pipes.

`WorkerState` is a worker's simulator and task function, shared with the Ray actors.
"""

from __future__ import annotations

import os
import pickle
import sys
import traceback
from dataclasses import dataclass
from typing import Any

from navmem.errors import NavmemError
from navmem.sim.base import SimulatorFactory
from navmem.workers.job import Task, TaskFn
from navmem.workers.scheduling import Collector, Scheduler


class WorkerState:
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
    state = WorkerState(factory, fn)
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


def run_inline(tasks: list[Task], fn: TaskFn, factory: SimulatorFactory, collector: Collector) -> None:
    """All tasks in this process, in order, one simulator."""
    state = WorkerState(factory, fn)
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


def run_local(tasks: list[Task], fn: TaskFn, factory: SimulatorFactory, workers: int,
               collector: Collector, scheduler: Scheduler) -> None:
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
