"""VLMB cross-validation (Move-to-Anything, Sec. 3.2-3.3): drop ambiguous or wrong episodes, each with a named reason.

Move-to-Anything collected 30K samples and kept 15K; its ablation (Tab. 5) shows the filtering is worth
several points of success rate. Each filter looks at one segment's view (`enrich.View`) and its
enriched sentence and returns a reason, or None to keep it. In order:

- **target too small** — fewer target pixels in the semantic frame than `min_target_pixels` or
  `min_target_fraction` of the frame;
- **target occluded** — less than `min_visible_fraction` of the target's silhouette is visible: the
  silhouette is the target rendered alone from the same pose (the numpy ray caster over a house
  holding just that object), so only other objects count as occluders, not the frame's border;
- **target not unique** — another object of the target's category shows in the frame;
- **names something not visible** — the sentence names an object category with no pixel in view
  (at least `min_mention_pixels`), or "the doorway" with no doorway header in view;
- **claim not true** — a ground-truth claim that does not hold (`verify_claim` re-checks each), or,
  for sentences without claims (chat replies), a colour or material word before the target that is
  not the target's, or a room kind that is not the target's room;
- **chat: rejected** / **chat: unclear verdict** — where a chat model is configured, it is shown the
  frame and the sentence and must answer yes.

`ValidationSummary` counts kept and rejected-per-reason segments and prints the table.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from navmem.data.chat import ChatClient, system_message, user_message
from navmem.data.pipelines.enrich import (
    MATERIAL_WORDS,
    Claim,
    Enrichment,
    GroundTruthConfig,
    GroundTruthEnricher,
    View,
    category_mentions,
)
from navmem.data.pipelines.scene_facts import pixel_counts
from navmem.errors import NavmemError
from navmem.scene.categories import COLORS, ROOM_KINDS
from navmem.scene.house import House
from navmem.sim.base import SimConfig
from navmem.sim.render_numpy import NumpyRenderer

FILTERS: tuple[str, ...] = ("too_small", "occluded", "not_unique", "not_visible", "claims")
REASONS: dict[str, str] = {
    "too_small": "target too small",
    "occluded": "target occluded",
    "not_unique": "target not unique",
    "not_visible": "names something not visible",
    "claims": "claim not true",
}
CHAT_REJECTED = "chat: rejected"
CHAT_UNCLEAR = "chat: unclear verdict"

VALIDATOR_SYSTEM = (
    "You are a strict checker of navigation instructions for a mobile robot. You receive an instruction and "
    "the robot's first camera image. Answer yes only if the instruction names exactly one target object that "
    "is clearly visible in the image, and every colour, material and spatial relation it states is visible "
    "and correct. Otherwise answer no. Reply with one word: yes or no."
)
VALIDATOR_USER = "Instruction: {sentence}\nIs this instruction unambiguous and correct for the image? Answer yes or no."


@dataclass(frozen=True)
class ValidationConfig:
    """Which filters run and their thresholds (module docstring)."""

    filters: tuple[str, ...] = FILTERS
    min_target_pixels: int = 20
    min_target_fraction: float = 0.002  # of the frame's pixels
    min_visible_fraction: float = 0.4  # of the unoccluded silhouette
    min_mention_pixels: int = 1

    def __post_init__(self) -> None:
        unknown = [f for f in self.filters if f not in FILTERS]
        if unknown:
            raise NavmemError(f"unknown validation filter(s) {unknown}; known: {', '.join(FILTERS)}")


@dataclass
class ValidationSummary:
    """Kept and rejected counts per reason, over segments or episodes."""

    kept: int = 0
    rejected: Counter[str] = field(default_factory=Counter)

    def add(self, reason: str | None) -> None:
        """Count one item: kept when `reason` is None, else rejected for `reason`."""
        if reason is None:
            self.kept += 1
        else:
            self.rejected[reason] += 1

    def merge(self, other: ValidationSummary) -> None:
        """Add another summary's counts to this one."""
        self.kept += other.kept
        self.rejected.update(other.rejected)

    @property
    def total(self) -> int:
        """Kept plus rejected."""
        return self.kept + sum(self.rejected.values())

    def to_dict(self) -> dict:
        """{"kept": n, "rejected": {reason: n}, "total": n} with reasons sorted."""
        return {"kept": self.kept, "rejected": dict(sorted(self.rejected.items())), "total": self.total}

    def format(self) -> str:
        """A plain-text table: kept, then each reason, with shares of the total."""
        total = max(self.total, 1)
        rows = [("kept", self.kept)] + sorted(self.rejected.items(), key=lambda kv: (-kv[1], kv[0]))
        width = max(len(r) for r, _ in rows)
        lines = [f"{r:<{width}}  {n:>7}  {100.0 * n / total:5.1f}%" for r, n in rows]
        return "\n".join(lines + [f"{'total':<{width}}  {self.total:>7}"])


def _target_alone(view: View) -> House:
    """A house holding only the view's target, its extent covering the target and the camera."""
    target, (px, py, pz) = view.target, view.state.position
    xs, zs, tops = [px], [pz], [py]
    for box in target.parts:
        r = math.hypot(box.half_extents[0], box.half_extents[2])
        xs += [box.center[0] - r, box.center[0] + r]
        zs += [box.center[2] - r, box.center[2] + r]
        tops.append(box.center[1] + box.half_extents[1])
    return House(seed=0, rooms=(), doors=(), objects=(target,), wall_height=max(tops) - min(0.0, py) + 1.0,
                 bounds=(min(xs), min(zs), max(xs), max(zs)))


def silhouette(view: View, sim_config: SimConfig) -> np.ndarray:
    """The target's pixels with nothing else in the scene: (H, W) bool, from the view's pose."""
    alone = _target_alone(view)
    renderer = NumpyRenderer(alone, replace(sim_config, renderer="numpy"))
    try:
        _, _, semantic = renderer.render(view.state)
    finally:
        renderer.close()
    return semantic == view.target_id


def visible_fraction(view: View, sim_config: SimConfig) -> float:
    """Visible target pixels over its unoccluded silhouette (1.0 when the silhouette is empty)."""
    sil = int(silhouette(view, sim_config).sum())
    seen = int((view.semantic == view.target_id).sum())
    return 1.0 if sil == 0 else min(1.0, seen / sil)


def verify_claim(view: View, claim: Claim, config: GroundTruthConfig = GroundTruthConfig()) -> bool:
    """Whether a claim holds in the view: re-derive the view's facts and look for it."""
    facts = GroundTruthEnricher(config).facts(view)
    return claim in facts.attributes.values() or any(claim == c for c, _ in facts.relations)


def sentence_mismatch(view: View, sentence: str) -> bool:
    """For a sentence without claims: a colour/material word before the target, or a room, that is wrong."""
    target = view.target
    low = sentence.lower()
    mentions = category_mentions(sentence)
    if mentions and mentions[0][1] == target.category:
        head = low[: mentions[0][0]]
        colours = [c for c in sorted(COLORS, key=len, reverse=True) if re.search(rf"\b{re.escape(c)}\b", head)]
        # "light grey" also contains "grey": drop names inside a longer matched one
        colours = [c for c in colours if not any(c != o and c in o for o in colours)]
        if any(c != target.color_name for c in colours):
            return True
        materials = [m for m, word in MATERIAL_WORDS.items() if re.search(rf"\b({re.escape(m)}|{re.escape(word)})\b", head)]
        if any(m != target.material_name for m in materials):
            return True
    room = next((r.kind for r in view.scene.rooms if r.room_id == target.room_id), None)
    for kind in ROOM_KINDS:
        if re.search(rf"\bin the {re.escape(kind)}\b", low) and kind != room:
            return True
    return False


class Validator:
    """Runs the configured filters, and the chat filter when a client is given (module docstring)."""

    def __init__(self, config: ValidationConfig, sim_config: SimConfig, chat: ChatClient | None = None,
                 ground_truth: GroundTruthConfig = GroundTruthConfig()) -> None:
        """Filters from `config`; the camera from `sim_config`; `chat` enables the chat-model filter."""
        self.config = config
        self.sim_config = sim_config
        self.chat = chat
        self.ground_truth = ground_truth

    def check(self, view: View, enrichment: Enrichment) -> str | None:
        """The first failing filter's reason for this segment, or None to keep it."""
        cfg, on = self.config, set(self.config.filters)
        sem = view.semantic
        counts = pixel_counts(sem)
        n = counts.get(view.target_id, 0)
        if "too_small" in on and n < max(cfg.min_target_pixels, math.ceil(cfg.min_target_fraction * sem.size)):
            return REASONS["too_small"]
        if "occluded" in on and visible_fraction(view, self.sim_config) < cfg.min_visible_fraction:
            return REASONS["occluded"]
        house = view.scene
        if "not_unique" in on:
            cat = view.target.category
            if any(i != view.target_id and house.object(i).category == cat for i in counts):
                return REASONS["not_unique"]
        if "not_visible" in on:
            seen = {house.object(i).category for i, c in counts.items() if c >= cfg.min_mention_pixels}
            if any(cat not in seen for _, cat in category_mentions(enrichment.sentence)):
                return REASONS["not_visible"]
            if re.search(r"\bdoorway\b", enrichment.sentence.lower()) and "door" not in seen:
                return REASONS["not_visible"]
        if "claims" in on:
            if enrichment.claims:
                facts = GroundTruthEnricher(self.ground_truth).facts(view)
                known = set(facts.attributes.values()) | {c for c, _ in facts.relations}
                if any(c not in known for c in enrichment.claims):
                    return REASONS["claims"]
            elif sentence_mismatch(view, enrichment.sentence):
                return REASONS["claims"]
        if self.chat is not None:
            return self._ask(view, enrichment.sentence)
        return None

    def _ask(self, view: View, sentence: str) -> str | None:
        assert self.chat is not None
        messages = [system_message(VALIDATOR_SYSTEM), user_message(VALIDATOR_USER.format(sentence=sentence), [view.rgb])]
        reply = self.chat.complete(messages, key=f"{view.episode_id}_{view.segment}")
        words = re.findall(r"[a-z]+", reply.text.lower())
        if words[:1] == ["yes"]:
            return None
        if words[:1] == ["no"]:
            return CHAT_REJECTED
        return CHAT_UNCLEAR


def summarise(reasons: Iterable[str | None]) -> ValidationSummary:
    """A summary of a stream of per-item reasons (None = kept)."""
    out = ValidationSummary()
    for r in reasons:
        out.add(r)
    return out
