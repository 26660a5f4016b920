"""Micro-batching: every model call of the server runs on one thread, steps of several episodes together.

Requests arrive on the event loop; their agents' work is queued here and run by one worker thread,
so the model is never called from two threads at once (and the event loop keeps answering while
it runs). A step waits for company only while more steps are on their way: after the first one
the worker keeps collecting until it holds every step that is in flight (`in_flight()`, the
episodes marked busy) or `max_batch` of them, or `max_wait` has passed since the first. A lone
client therefore never waits; sixteen clients stepping together run as one `act_batch` call.
Other work (opening an episode runs the agent's reset, which builds its prompt cache) runs alone,
in arrival order. `max_batch=1` turns batching off.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass
class _Step:
    agent: Any
    obs: Any
    future: concurrent.futures.Future


@dataclass
class _Call:
    fn: Callable[[], Any]
    future: concurrent.futures.Future


class Batcher:
    """The model thread (module doc). `act_batch(agents, observations)` returns one result per step."""

    def __init__(self, act_batch: Callable[[Sequence[Any], Sequence[Any]], list[Any]], max_batch: int,
                 max_wait: float, in_flight: Callable[[], int] = lambda: 1) -> None:  # fmt: skip
        """`max_wait` in seconds; `in_flight()` counts the steps that have begun (queued or not)."""
        self.act_batch = act_batch
        self.max_batch = max(1, int(max_batch))
        self.max_wait = max(0.0, float(max_wait))
        self.in_flight = in_flight
        self._queue: queue.Queue[_Step | _Call | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="navmem-serve-model", daemon=True)
        self.batches = 0
        self.batched_steps = 0
        self.busy_seconds = 0.0  # time spent in act_batch: the model's own cost, whatever the transport's

    def start(self) -> None:
        """Start the model thread."""
        self._thread.start()

    def stop(self) -> None:
        """Finish what is queued, then end the model thread."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()

    async def step(self, agent: Any, obs: Any) -> Any:
        """One step of `agent` on `obs`, batched with whatever other episodes' steps come with it."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put(_Step(agent, obs, future))
        return await asyncio.wrap_future(future)

    async def call(self, fn: Callable[[], Any]) -> Any:
        """`fn()` on the model thread, alone."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put(_Call(fn, future))
        return await asyncio.wrap_future(future)

    def _run(self) -> None:
        pending: list[_Step | _Call | None] = []
        while True:
            item = pending.pop(0) if pending else self._queue.get()
            if item is None:
                return
            if isinstance(item, _Call):
                _settle(item.future, item.fn)
                continue
            steps = [item]
            deadline = time.monotonic() + self.max_wait
            while len(steps) < self.max_batch:
                try:
                    nxt = self._queue.get_nowait()
                except queue.Empty:
                    wait = deadline - time.monotonic()
                    if wait <= 0 or len(steps) >= self.in_flight():
                        break
                    try:
                        nxt = self._queue.get(timeout=min(wait, 0.0005))
                    except queue.Empty:
                        continue
                if not isinstance(nxt, _Step):
                    pending.append(nxt)  # a call or the stop: after this batch, in order
                    break
                steps.append(nxt)
            self._run_steps(steps)

    def _run_steps(self, steps: list[_Step]) -> None:
        self.batches += 1
        self.batched_steps += len(steps)
        start = time.perf_counter()
        try:
            results = self.act_batch([s.agent for s in steps], [s.obs for s in steps])
        except BaseException as exc:  # a bug: every waiting request hears of it, the thread lives on
            for s in steps:
                s.future.set_exception(exc)
            return
        finally:
            self.busy_seconds += time.perf_counter() - start
        for s, result in zip(steps, results):
            s.future.set_result(result)


def _settle(future: concurrent.futures.Future, fn: Callable[[], Any]) -> None:
    try:
        future.set_result(fn())
    except BaseException as exc:
        future.set_exception(exc)
