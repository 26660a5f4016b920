"""The worker engine: same results inline, over local processes and on Ray; scene affinity; retries.

The task functions and the simulator double are module-level so spawned workers and Ray actors
import them by name (this folder is on the driver's sys.path, which both inherit).
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from navmem.errors import NavmemError
from navmem.workers import EngineConfig, Task, TaskFailedError, run_tasks
from navmem.workers.scheduling import Scheduler


class SceneSim:
    """Counts the scene loads that change the scene, as a real simulator's expensive setup."""

    def __init__(self) -> None:
        self.scene: str | None = None
        self.setups = 0

    def load_scene(self, scene_id: str) -> None:
        if scene_id != self.scene:
            self.scene = scene_id
            self.setups += 1

    def close(self) -> None:
        pass


def square(sim: SceneSim, payload: int) -> tuple[str, int, int, int]:
    """(scene, payload squared, worker pid, setups so far)."""
    return sim.scene, payload * payload, os.getpid(), sim.setups


def die_once(sim: SceneSim, payload: tuple[str, int]) -> int:
    """SIGKILLs its own worker the first time (a marker file remembers), then succeeds."""
    marker, value = payload
    if not os.path.exists(marker):
        Path(marker).write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)
    return value


def always_die(sim: SceneSim, payload: int) -> int:
    """A worker killer for payload 0: that task can never finish; others return their payload."""
    if payload == 0:
        os.kill(os.getpid(), signal.SIGKILL)
    return payload


def buggy(sim: SceneSim, payload: tuple[str, str]) -> str:
    """Raises a bug for the task called 'bad'; records each attempt in the log file."""
    log, name = payload
    with open(log, "a") as fh:
        fh.write(name + "\n")
    if name == "bad":
        raise ValueError("a bug in the task")
    if name == "input":
        raise NavmemError("episode x: radius must be > 0")
    return name


def jobs(n: int = 12, scenes: int = 3) -> list[Task]:
    return [Task(f"t{i:02d}", f"scene_{i % scenes}", i) for i in range(n)]


def collect(tasks: list[Task], fn, engine: EngineConfig, ordered: bool = True, stop_after: int | None = None):
    seen: list[tuple[str, object]] = []

    def on_result(task: Task, result: object) -> bool:
        seen.append((task.name, result))
        return stop_after is None or len(seen) < stop_after

    run_tasks(tasks, fn, SceneSim, engine, on_result, ordered=ordered)
    return seen


def test_inline_and_two_processes_give_the_same_results_in_task_order():
    tasks = jobs()
    inline = collect(tasks, square, EngineConfig(workers=1))
    local = collect(tasks, square, EngineConfig(workers=2))
    assert [name for name, _ in local] == [t.name for t in sorted(tasks, key=lambda t: t.name)] == [n for n, _ in inline]
    assert [(r[0], r[1]) for _, r in local] == [(r[0], r[1]) for _, r in inline]
    assert [(r[0], r[1]) for _, r in inline] == [(t.scene_id, t.payload ** 2) for t in tasks]
    # Two workers really ran and kept to their scenes: 3 scenes cost at most 3 setups, plus one for
    # the last scene, which the first worker to run out of untouched scenes shares.
    pids = {r[2] for _, r in local}
    assert len(pids) == 2 and os.getpid() not in pids
    setups = {pid: max(r[3] for _, r in local if r[2] == pid) for pid in pids}
    assert sum(setups.values()) <= 4


def test_scheduler_keeps_workers_on_a_scene_and_splits_only_when_scenes_run_out():
    tasks = [Task(f"a{i}", "A", i) for i in range(4)] + [Task("b0", "B", 0)]
    s = Scheduler(tasks)
    first = s.next_for(None, tasks)
    s.start(tasks[first].scene_id)
    second = s.next_for(None, tasks)  # the other worker goes to the untouched scene B
    s.start(tasks[second].scene_id)
    assert tasks[first].scene_id == "A" and tasks[second].scene_id == "B"
    assert tasks[s.next_for("A", tasks)].scene_id == "A"  # more of the same scene
    s.stop("B")
    assert tasks[s.next_for("B", tasks)].scene_id == "A"  # B is done: split A


def test_ordered_jobs_start_scenes_in_task_order_unordered_the_biggest_first():
    tasks = [Task("a0", "A", 0)] + [Task(f"b{i}", "B", i) for i in range(3)]
    assert tasks[Scheduler(tasks, ordered=True).next_for(None, tasks)].scene_id == "A"
    assert tasks[Scheduler(tasks, ordered=False).next_for(None, tasks)].scene_id == "B"


def test_early_stop_delivers_exactly_that_many():
    seen = collect(jobs(), square, EngineConfig(workers=2), stop_after=3)
    assert [n for n, _ in seen] == ["t00", "t01", "t02"]


@pytest.mark.parametrize("workers", [1, 2], ids=["inline", "two-processes"])
def test_a_bug_is_retried_once_then_reported_by_name(tmp_path, workers):
    log = tmp_path / "log"
    tasks = [Task("ok", "s", (str(log), "ok")), Task("bad", "s", (str(log), "bad"))]
    with pytest.raises(TaskFailedError, match=r"(?s)task 'bad' failed 2 times.*ValueError: a bug in the task"):
        collect(tasks, buggy, EngineConfig(workers=workers))
    assert log.read_text().split().count("bad") == 2


@pytest.mark.parametrize("workers", [1, 2], ids=["inline", "two-processes"])
def test_bad_input_is_reported_at_once_not_retried(tmp_path, workers):
    log = tmp_path / "log"
    with pytest.raises(NavmemError, match="episode x: radius must be > 0"):
        collect([Task("input", "s", (str(log), "input"))], buggy, EngineConfig(workers=workers))
    assert log.read_text().split() == ["input"]


def test_a_worker_killed_mid_task_is_replaced_and_the_task_retried(tmp_path):
    marker = tmp_path / "marker"
    tasks = [Task(f"t{i}", f"s{i % 2}", (str(marker), i)) for i in range(4)]
    seen = collect(tasks, die_once, EngineConfig(workers=2))
    assert marker.read_text() == "died"
    assert seen == [(f"t{i}", i) for i in range(4)]


def test_a_task_whose_worker_always_dies_is_reported_by_name():
    with pytest.raises(TaskFailedError, match=r"task 'doomed' failed 2 times.*worker process died \(exit code -9\)"):
        collect([Task("doomed", "s", 0), Task("fine", "s", 1)], always_die, EngineConfig(workers=2))


@pytest.mark.parametrize("workers, ray, message", [
    (0, None, "--workers must be an integer >= 1, got 0"),
    (True, None, "--workers must be an integer >= 1"),
    (2000, None, "more than 1024"),
    (1, "", "--ray must be 'auto' or a cluster address"),
], ids=["zero", "bool", "huge", "empty-ray"])
def test_engine_config_refuses_bad_values(workers, ray, message):
    with pytest.raises(NavmemError, match=message):
        EngineConfig(workers=workers, ray=ray)


def test_task_names_must_be_unique():
    with pytest.raises(NavmemError, match="unique"):
        run_tasks([Task("a", "s"), Task("a", "s")], square, SceneSim)


# ----------------------------------------------------------------------------- Ray
@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance for this module, limited to 2 CPUs."""
    ray = pytest.importorskip("ray")
    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield ray
    ray.shutdown()


def test_ray_gives_the_local_results_and_retries_a_killed_actor(ray_instance, tmp_path):
    tasks = jobs(8, scenes=2)
    local = collect(tasks, square, EngineConfig(workers=2))
    on_ray = collect(tasks, square, EngineConfig(workers=2, ray="auto"))
    assert [(n, r[:2]) for n, r in on_ray] == [(n, r[:2]) for n, r in local]
    assert len({r[2] for _, r in on_ray}) == 2  # two actors
    marker = tmp_path / "marker"
    retried = collect([Task(f"k{i}", "s", (str(marker), i)) for i in range(3)], die_once,
                      EngineConfig(workers=2, ray="auto"))
    assert marker.exists() and retried == [(f"k{i}", i) for i in range(3)]


def test_ray_reports_bugs_by_name_and_bad_input_at_once(ray_instance, tmp_path):
    log = tmp_path / "log"
    with pytest.raises(TaskFailedError, match=r"(?s)task 'bad' failed 2 times.*ValueError"):
        collect([Task("bad", "s", (str(log), "bad"))], buggy, EngineConfig(workers=1, ray="auto"))
    with pytest.raises(NavmemError, match="radius must be > 0"):
        collect([Task("input", "s", (str(log), "input"))], buggy, EngineConfig(workers=1, ray="auto"))
    with pytest.raises(TaskFailedError, match=r"task 'doomed' failed 2 times.*Ray worker died"):
        collect([Task("doomed", "s", 0)], always_die, EngineConfig(workers=1, ray="auto"))


def test_an_unreachable_ray_cluster_is_refused_quickly():
    from navmem.workers import check_engine

    pytest.importorskip("ray")
    with pytest.raises(NavmemError, match=r"--ray 127.0.0.1:1: no Ray cluster answers there"):
        check_engine(EngineConfig(ray="127.0.0.1:1"), timeout_s=2)
    with pytest.raises(NavmemError, match="expected 'auto' or HOST:PORT"):
        check_engine(EngineConfig(ray="nowhere"))
