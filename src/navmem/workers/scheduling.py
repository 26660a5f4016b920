"""Which task a free worker runs next (`Scheduler`), and what becomes of its reply (`Collector`).

Both backends, local processes and Ray actors, drive the same two objects, so they share one
scene-keeping rule, one retry rule and one ordering of the results.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Sequence
from typing import Any

from navmem.errors import NavmemError
from navmem.workers.job import MAX_ATTEMPTS, OnResult, Task, TaskFailedError


class Scheduler:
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


class Collector:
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
