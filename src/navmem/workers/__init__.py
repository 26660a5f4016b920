"""One scene-sharded worker engine for evaluation and generation: local processes or Ray.

A job is a list of `Task`s (a name, the scene it runs in, a picklable payload) and one task
function `fn(sim, payload) -> result`. Each worker builds one simulator from a picklable
`SimulatorFactory` (on its first task), and before each task calls `sim.load_scene(task.scene_id)`;
a scene loads once per worker because workers keep to one scene while it has tasks left (see
`scheduling.Scheduler`). Only the driver (the calling process) sees results, through `on_result`, so only
the driver writes files: workers on other machines need no shared filesystem.

Backends (`EngineConfig`):

- local (default): `workers` spawned processes (spawn, not fork: GL contexts and torch threads
  do not survive a fork). With one worker the tasks run in this process (no spawn cost).
  Workers ask the kernel to kill them when the driver dies (PR_SET_PDEATHSIG), so a kill -9 of
  the driver leaves no orphan behind the next run's back.
- Ray (`navmem.workers.ray_backend`, the optional `navmem[ray]` extra; `ray="auto"` starts a local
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

Modules: `job` (tasks, engine settings, failures), `scheduling` (which task a free worker runs
next, and the results and retries), `local` (this process, or spawned processes), `ray_backend`
(Ray actors), `engine` (the entry points, `run_tasks` and `check_engine`).
"""

from navmem.workers.engine import check_engine, run_tasks
from navmem.workers.job import EngineConfig, Task, TaskFailedError

__all__ = ["EngineConfig", "Task", "TaskFailedError", "check_engine", "run_tasks"]
