"""VLMB Stage 3, composition (Move-to-Anything, Sec. 3.2-3.3): multi-step instructions from chained segments.

Stage 1 chains N move-to segments without a reset (segment k+1 starts where the follower stopped
for segment k); Stage 2 enriches each segment from its own first frame. Composition joins the
segment sentences into one executable multi-step instruction in Move-to-Anything's form,

    "move to the couch, then move to the tan couch"

and writes each segment's sentence into its goal, so a multi-step evaluation can hand the agent
one sub-instruction at a time or the whole chain. Move-to-Anything keeps compositions for evaluation only
("multi-step instruction compositions are exclusively included in the evaluation set"), so a
composed episode is marked `info["eval_only"] = True` unless the caller says otherwise.
`split_composed` inverts `compose_instruction`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from navmem.episode import Episode
from navmem.errors import NavmemError

THEN = ", then "


def compose_instruction(parts: Sequence[str], connective: str = THEN) -> str:
    """Join segment sentences: "a, then b, then c" (each part's final full stop dropped)."""
    cleaned = [p.strip().rstrip(".").strip() for p in parts]
    if not cleaned or any(not p for p in cleaned):
        raise NavmemError(f"cannot compose an instruction from {list(parts)!r}: every part must be a non-empty sentence")
    if any(connective in p for p in cleaned):
        raise NavmemError(f"a part already contains the connective {connective!r}: {cleaned!r}")
    return connective.join(cleaned)


def split_composed(text: str, connective: str = THEN) -> list[str]:
    """The segment sentences of a composed instruction."""
    return [p.strip() for p in text.split(connective)]


def compose_episode(episode: Episode, sentences: Sequence[str], eval_only: bool = True,
                    connective: str = THEN) -> Episode:
    """The episode with one sentence per goal written in and the composed instruction (module doc).

    `info` keeps the Stage-1 instructions under "base_instructions", and gains "eval_only" and
    "stage": 3 for chains of more than one segment (a single segment is not a composition: stage 2).
    """
    if len(sentences) != len(episode.goals):
        raise NavmemError(
            f"episode {episode.episode_id}: {len(sentences)} sentences for {len(episode.goals)} goals"
        )
    goals = tuple(replace(g, instruction=s.strip().rstrip(".").strip()) for g, s in zip(episode.goals, sentences))
    multi = len(goals) > 1
    info = dict(episode.info)
    info["base_instructions"] = [g.instruction for g in episode.goals]
    info["eval_only"] = bool(eval_only and multi)
    info["stage"] = 3 if multi else 2
    instruction = compose_instruction([g.instruction for g in goals], connective) if multi else goals[0].instruction
    return replace(episode, goals=goals, instruction=instruction, info=info)
