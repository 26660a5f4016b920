"""The server's episodes: one agent each, bounded in number, in steps and in idle time.

An episode id is 128 random bits (`secrets`), so one client cannot guess another's. An episode is
gone once closed or expired (idle longer than `idle_timeout`); its id is remembered (a bounded
record of the most recent ones) so that a late step is told which happened (HTTP 410) rather than
that the id was never known (404), and never reaches another episode's state. When every slot is
taken, the episodes idle past the timeout are expired first; if none is, a new one is refused
(429). An episode's memory grows with its steps (the hiermem long-term features, the navigator's
KV cache up to its frame bound), so an episode is bounded to `max_steps` steps between resets (409 past that).
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from navmem.serve.protocol import ServeError

GONE_REMEMBERED = 10_000  # ids of ended episodes kept to say why they ended


@dataclass
class LiveEpisode:
    """One robot's episode: its agent, the camera's frame size, its step count and last use."""

    eid: str
    agent: Any
    size: tuple[int, int]  # (height, width) of every frame
    needs: tuple[str, ...]
    steps: int = 0
    last_used: float = field(default_factory=time.monotonic)
    busy: bool = False  # a step is in flight: a second one at once is refused


class EpisodeRegistry:
    """Episodes by id, with the bounds of the module doc; every method is thread-safe."""

    def __init__(self, max_episodes: int, idle_timeout: float, max_steps: int,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        """`idle_timeout` in seconds; `clock` is injectable so expiry is tested without waiting."""
        self.max_episodes = int(max_episodes)
        self.idle_timeout = float(idle_timeout)
        self.max_steps = int(max_steps)
        self.clock = clock
        self._episodes: OrderedDict[str, LiveEpisode] = OrderedDict()  # least recently used first
        self._gone: OrderedDict[str, str] = OrderedDict()  # id -> why it ended
        self._lock = threading.Lock()
        self.expired = 0

    def __len__(self) -> int:
        with self._lock:
            return len(self._episodes)

    def open(self, agent: Any, size: tuple[int, int], needs: tuple[str, ...]) -> LiveEpisode:
        """A new episode for `agent`; 429 when full of episodes used within the idle timeout."""
        with self._lock:
            self._expire_locked()
            if len(self._episodes) >= self.max_episodes:
                raise ServeError(429, None, f"too many episodes (at most {self.max_episodes}); close one "
                                            "or wait for an idle one to expire")  # fmt: skip
            eid = secrets.token_hex(16)
            episode = LiveEpisode(eid, agent, size, needs, last_used=self.clock())
            self._episodes[eid] = episode
            return episode

    def replace(self, eid: str, agent: Any, size: tuple[int, int], needs: tuple[str, ...]) -> LiveEpisode:
        """Reset episode `eid` to a new agent (a new episode), keeping its id."""
        with self._lock:
            old = self._get_locked(eid)
            if old.busy:
                raise ServeError(409, None, f"episode {eid}: a step is in flight; reset after it")
            episode = LiveEpisode(eid, agent, size, needs, last_used=self.clock())
            self._episodes[eid] = episode
            self._episodes.move_to_end(eid)
            return episode

    def ids(self) -> list[str]:
        """The ids of the open episodes, least recently used first."""
        with self._lock:
            return list(self._episodes)

    def require(self, eid: str) -> None:
        """404/410 unless episode `eid` is open."""
        with self._lock:
            self._get_locked(eid)

    def begin_step(self, eid: str) -> LiveEpisode:
        """The episode for one step, marked busy; 404/410 for an unknown or ended one, 409 if busy or full."""
        with self._lock:
            episode = self._get_locked(eid)
            if episode.busy:
                raise ServeError(409, None, f"episode {eid}: a step is already in flight (send one at a time)")
            if episode.steps >= self.max_steps:
                raise ServeError(409, None, f"episode {eid}: reached its {self.max_steps} steps; reset it")
            episode.busy = True
            episode.last_used = self.clock()
            self._episodes.move_to_end(eid)
            return episode

    def end_step(self, episode: LiveEpisode, counted: bool) -> int:
        """Release the episode after a step; the step index (from 0) when it was counted."""
        with self._lock:
            episode.busy = False
            episode.last_used = self.clock()
            if counted:
                episode.steps += 1
            return episode.steps - 1

    def close(self, eid: str) -> None:
        """End episode `eid` (its id answers 410 from now on)."""
        with self._lock:
            self._get_locked(eid)
            self._end_locked(eid, "closed")

    def sweep(self) -> int:
        """Expire every episode idle past the timeout; how many were."""
        with self._lock:
            return self._expire_locked()

    def _get_locked(self, eid: str) -> LiveEpisode:
        self._expire_locked()
        episode = self._episodes.get(eid)
        if episode is not None:
            return episode
        why = self._gone.get(eid)
        if why is not None:
            raise ServeError(410, "episode", f"episode {eid} was {why}; open a new one")
        raise ServeError(404, "episode", f"unknown episode {eid[:64]!r}")

    def _expire_locked(self) -> int:
        now = self.clock()
        stale = [s.eid for s in self._episodes.values() if not s.busy and now - s.last_used > self.idle_timeout]
        for eid in stale:
            self._end_locked(eid, f"expired after {self.idle_timeout:g} s idle")
        self.expired += len(stale)
        return len(stale)

    def _end_locked(self, eid: str, why: str) -> None:
        self._episodes.pop(eid, None)
        self._gone[eid] = why
        while len(self._gone) > GONE_REMEMBERED:
            self._gone.popitem(last=False)
