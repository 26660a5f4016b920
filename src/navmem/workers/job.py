"""A job of the worker engine: its tasks, how it runs (`EngineConfig`), and how a task fails."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from navmem.errors import NavmemError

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
