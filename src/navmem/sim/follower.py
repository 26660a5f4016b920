"""A shortest-path follower: the oracle that drives data generation and the oracle agent.

At each step it scores every heading reachable by turning (the current one plus whole multiples
of the turn angle) by where one forward step at that heading would end under the simulator's own
motion model, read off the goal's geodesic distance field. The best heading wins; the follower
turns towards it, or moves when it already faces it. Evaluating the field one step ahead is a
look-ahead along the shortest path: near a corner the best heading already points past it, so
the follower cuts corners as tightly as the inflated map allows. Because candidate moves go
through the same sliding motion model, a heading whose step would scrape a wall is penalised
and one that would not move at all never wins, so the follower does not wedge itself.

The heading chosen at a spot is kept while the follower turns towards it there, so it never
dithers between turns, and every forward step strictly shortens the geodesic distance, so it
always terminates.

It is written against the `Simulator` protocol only (`geodesic_distances`, `snap`,
`preview_forward` and the actuation settings of `config`), so it drives any backend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from navmem.sim.base import Action, AgentState, Simulator, wrap_heading

Vec3 = tuple[float, float, float]

GOAL_SNAP = 1.5  # metres: how far an object's centre may lie from the navigable point it stands for


class ShortestPathFollower:
    """Greedy-on-the-geodesic-field follower (see module doc)."""

    def __init__(
        self,
        sim: Simulator,
        stop_margin: float = 0.1,
        collision_penalty: float = 0.25,
        turn_penalty: float = 0.002,
        min_progress: float = 1e-3,
    ) -> None:
        """A follower on `sim`'s loaded scene (read at every call: the simulator may load another).

        stop_margin: STOP once the geodesic distance is below radius - stop_margin, a safety margin
        against re-measuring the same distance differently. collision_penalty (m) is charged to a
        move that slides along a wall; turn_penalty (m per turn) breaks ties towards the current
        heading. A move must shorten the distance by min_progress (m) to count as progress.
        """
        self.sim = sim
        self.turn = math.radians(sim.config.turn_deg)
        self.stop_margin = float(stop_margin)
        self.collision_penalty = float(collision_penalty)
        self.turn_penalty = float(turn_penalty)
        self.min_progress = float(min_progress)
        n = int(round(360.0 / sim.config.turn_deg))
        # Signed turn counts -n/2+1 .. n/2: every heading reachable by turning, each by its shortest way.
        self._turns = np.arange(-((n - 1) // 2), n // 2 + 1)
        # (x, z, goal, chosen absolute heading) of the last decision that was a turn.
        self._plan: tuple[float, float, tuple, float] | None = None

    def distance(self, position: Sequence[float], goal: Sequence[float]) -> float:
        """Geodesic distance from position to goal in the simulator's scene."""
        return float(self.sim.geodesic_distance(tuple(position), tuple(goal)))  # type: ignore[arg-type]

    def next_action(self, state: AgentState, goal: Sequence[float], radius: float) -> Action:
        """The next action towards goal: STOP inside radius (less the margin) or when no move helps."""
        target_point = self._goal_point(goal)
        x, y, z = state.position
        here = float(self.sim.geodesic_distances([state.position], target_point)[0])
        if not math.isfinite(here) or here < radius - self.stop_margin:
            return Action.STOP
        plan = self._plan
        if plan is not None and plan[:3] == (x, z, tuple(goal)):
            # Same spot as the last call (only turned since): keep turning to the heading chosen there,
            # so a near-tie between two headings cannot make the follower turn back and forth.
            target = plan[3]
        else:
            headings = state.heading + self._turns * self.turn
            ends, collided = self.sim.preview_forward(state.position, headings)
            after = self.sim.geodesic_distances(ends, target_point)
            progress = here - after
            score = after + self.collision_penalty * collided + self.turn_penalty * np.abs(self._turns)
            score[~(progress > self.min_progress)] = np.inf
            best = int(np.argmin(score))
            if not math.isfinite(score[best]):
                self._plan = None
                return Action.STOP  # nothing gets closer: stopping here is the best this map allows
            target = float(headings[best])
            self._plan = (x, z, tuple(goal), target)
        turns = round(math.remainder(target - state.heading, 2 * math.pi) / self.turn)
        if turns > 0:
            return Action.TURN_LEFT
        if turns < 0:
            return Action.TURN_RIGHT
        self._plan = None
        return Action.MOVE_FORWARD

    def simulate(self, state: AgentState, action: Action) -> AgentState:
        """The state after `action` under the simulator's motion model (no rendering, the agent stays)."""
        if action == Action.TURN_LEFT:
            return AgentState(state.position, wrap_heading(state.heading + self.turn))
        if action == Action.TURN_RIGHT:
            return AgentState(state.position, wrap_heading(state.heading - self.turn))
        if action != Action.MOVE_FORWARD:
            return state
        ends, _ = self.sim.preview_forward(state.position, np.array([state.heading]))
        return AgentState((float(ends[0, 0]), state.position[1], float(ends[0, 2])), state.heading)

    def follow(
        self, state: AgentState, goal: Sequence[float], radius: float, max_steps: int = 150
    ) -> list[Action]:
        """Plan a whole approach by simulating the motion model (no rendering).

        Returns the actions taken; the last one is STOP exactly when the follower stopped within
        max_steps, so `actions[-1] == Action.STOP` tells a sampler the goal is reachable in time.
        """
        return self.rollout(state, goal, radius, max_steps)[0]

    def rollout(
        self, state: AgentState, goal: Sequence[float], radius: float, max_steps: int = 150
    ) -> tuple[list[Action], list[AgentState]]:
        """Like `follow`, also returning the states visited (the start first, one per action after)."""
        actions: list[Action] = []
        states = [state]
        for _ in range(max_steps):
            action = self.next_action(state, goal, radius)
            actions.append(action)
            if action == Action.STOP:
                states.append(state)
                break
            state = self.simulate(state, action)
            states.append(state)
        return actions, states

    def _goal_point(self, goal: Sequence[float]) -> Vec3:
        """The goal as a navigable point (object centres are snapped, as geodesic_distance does)."""
        g = (float(goal[0]), float(goal[1]), float(goal[2]))
        snapped = self.sim.snap(g, GOAL_SNAP)
        return snapped if snapped is not None else g
