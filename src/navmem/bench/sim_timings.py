"""The embedded backend's own speed: timed walks, renderer passes, distance fields, follower calls.

These measurements read the embedded simulator's internals (its navigation grid, follower and
renderer); `navmem bench sim` (navmem.bench.sim) runs and prints them. They stand with the other
benchmarks, above the simulator, so that nothing in `sim/` depends on how it is measured.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from navmem.bench.timing import MIN_REPEATS, Timing, paired_ratio


class RandomWalk:
    """A seeded walk with a realistic action mix: runs of 1-4 forward steps (70%) and runs of 1-6
    turns (30%), as an agent scanning or rounding a corner; after a collision it turns away for
    2-7 steps, so it bumps into walls now and then without grinding against them."""

    def __init__(self, rng: np.random.Generator) -> None:
        """The walk draws every choice from `rng`."""
        self.rng = rng
        self._queue: list[int] = []

    def next(self, collided: bool) -> int:
        """The next action (an `Action` value), given whether the last step collided."""
        from navmem.sim.base import Action

        if collided:
            turn = Action.TURN_LEFT if self.rng.random() < 0.5 else Action.TURN_RIGHT
            self._queue = [int(turn)] * int(self.rng.integers(2, 8))
        if not self._queue:
            if self.rng.random() < 0.7:
                self._queue = [int(Action.MOVE_FORWARD)] * int(self.rng.integers(1, 5))
            else:
                turn = Action.TURN_LEFT if self.rng.random() < 0.5 else Action.TURN_RIGHT
                self._queue = [int(turn)] * int(self.rng.integers(1, 7))
        return self._queue.pop()


def _start_state(sim: Any, rng: np.random.Generator) -> Any:
    from navmem.sim.base import AgentState

    point = sim.navgrid.sample_navigable(rng, island=sim.navgrid.largest_island)
    return AgentState(tuple(float(v) for v in point), float(rng.uniform(-math.pi, math.pi)))


def bench_renderer(
    house: Any, renderer: str, resolution: int, steps: int, seed: int, repeats: int = MIN_REPEATS
) -> dict[str, Any]:
    """Time `steps` simulator steps with one renderer, and the renderer alone on the same poses.

    The walk is recorded once (its choices react to collisions), then replayed from the same start;
    each round times one simulator pass and then one renderer pass, so both sides of the ratio see
    the same state of a shared machine.
    """
    from navmem.sim.base import Action, SimConfig
    from navmem.sim.embedded import EmbeddedSimulator
    from navmem.sim.renderer import make_renderer

    config = SimConfig(width=resolution, height=resolution, renderer=renderer)
    rng = np.random.default_rng(seed)
    sim = EmbeddedSimulator(config, house)
    try:
        start = _start_state(sim, rng)
        sim.set_state(start)
        walk = RandomWalk(rng)
        actions: list[Action] = []
        collided = False
        for _ in range(steps):
            actions.append(Action(walk.next(collided)))
            collided = bool(sim.step(actions[-1]).collided)  # also warms caches and the GL pipeline
        rend = make_renderer(house, config)
        try:
            step_times, render_times = [], []
            states = [sim.set_state(start).state]
            for action in actions:  # the poses the walk visits, for the renderer pass
                states.append(sim.step(action).state)
            rend.render(states[0])
            for _ in range(max(repeats, MIN_REPEATS)):
                sim.set_state(start)
                collisions = 0
                t0 = time.perf_counter()
                for action in actions:
                    collisions += sim.step(action).collided
                step_times.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                for s in states[1:]:
                    rend.render(s)
                render_times.append(time.perf_counter() - t0)
            device = getattr(rend, "device", "cpu (numpy)")
        finally:
            rend.close()
    finally:
        sim.close()
    step, render = Timing.of(step_times), Timing.of(render_times)
    ratio = paired_ratio(step_times, render_times)
    boxes = sum(len(o.parts) for o in house.objects)
    return {
        "bench": "sim",
        "renderer": renderer,
        "resolution": resolution,
        "steps_per_s": round(steps / step.median, 1),
        "steps_per_s_min": round(steps / step.max, 1),
        "steps_per_s_max": round(steps / step.min, 1),
        "render_fps": round(steps / render.median, 1),
        "render_fps_min": round(steps / render.max, 1),
        "render_fps_max": round(steps / render.min, 1),
        "step_over_render": round(ratio.median, 3),
        "step_over_render_min": round(ratio.min, 3),
        "step_over_render_max": round(ratio.max, 3),
        "steps": steps,
        "rounds": step.n,
        "collision_rate": round(collisions / steps, 3),
        "boxes": boxes,
        "device": device,
    }


def bench_distance_field(house: Any, runs: int, seed: int) -> dict[str, Any]:
    """Milliseconds per geodesic distance field on the simulator's grid, each from a fresh source."""
    from navmem.sim.base import SimConfig
    from navmem.sim.embedded import EmbeddedSimulator

    sim = EmbeddedSimulator(SimConfig(width=8, height=8, renderer="numpy"), house)  # its grid settings
    grid = sim.navgrid
    sim.close()
    rng = np.random.default_rng(seed)
    island = grid.largest_island
    times = []
    for _ in range(runs):
        source = grid.sample_navigable(rng, island=island)
        t0 = time.perf_counter()
        grid.distance_field(source)
        times.append(time.perf_counter() - t0)
    return {
        "bench": "sim",
        "measure": "distance_field",
        "rooms": len(house.rooms),
        "grid_shape": list(grid.shape),
        "runs": runs,
        "ms_median": round(1e3 * float(np.median(times)), 2),
        "ms_min": round(1e3 * float(np.min(times)), 2),
        "ms_max": round(1e3 * float(np.max(times)), 2),
    }


def bench_follower(house: Any, calls: int, seed: int) -> dict[str, Any]:
    """Milliseconds per follower decision while driving a simulator to a sequence of goals."""
    from navmem.sim.base import Action, SimConfig
    from navmem.sim.embedded import EmbeddedSimulator

    # rendering is not what is measured here: keep the images tiny
    sim = EmbeddedSimulator(SimConfig(width=8, height=8, renderer="numpy"), house)
    rng = np.random.default_rng(seed)
    island = sim.navgrid.largest_island
    times: list[float] = []
    first_of_goal: list[bool] = []
    try:
        state = sim.set_state(_start_state(sim, rng)).state
        goal = sim.navgrid.sample_navigable(rng, island=island)
        new_goal = True
        while len(times) < calls:
            t0 = time.perf_counter()
            action = sim.follower.next_action(state, goal, 0.2)
            times.append(time.perf_counter() - t0)
            first_of_goal.append(new_goal)
            new_goal = False
            if action == Action.STOP:
                goal = sim.navgrid.sample_navigable(rng, island=island)
                new_goal = True
                continue
            state = sim.step(action).state
    finally:
        sim.close()
    arr = np.array(times)
    steady = arr[~np.array(first_of_goal)]
    return {
        "bench": "sim",
        "measure": "follower_step",
        "calls": calls,
        "goals": int(sum(first_of_goal)),
        "ms_mean": round(1e3 * float(arr.mean()), 3),
        "ms_steady_median": round(1e3 * float(np.median(steady)), 3) if steady.size else None,
        "ms_steady_min": round(1e3 * float(np.min(steady)), 3) if steady.size else None,
        "ms_steady_max": round(1e3 * float(np.max(steady)), 3) if steady.size else None,
    }
