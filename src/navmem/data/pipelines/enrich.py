"""VLMB Stage 2, enrichment (Move-to-Anything, Sec. 3.2 and Appendix A.2): one executable, richer sentence per segment.

A segment's *view* is its first frame: RGB, the semantic observation and the pose. An `Enricher`
turns "move to the sofa" plus the view into one sentence that keeps the target and adds only what
the view shows, or rejects the segment with a named reason. Two implementations:

- `GroundTruthEnricher` reads the house's scene graph and writes the sentence from templates in
  Move-to-Anything's two styles (semantic attributes, spatial relations to salient visible anchors, or both,
  or the base instruction unchanged). It returns, beside the sentence, the structured `Claim`s it
  made, so validation and tests can check each one. What counts as visible and true:
  * *visible*: an object is in view when the semantic frame has at least `min_anchor_pixels` of it;
  * *colour*: the scene graph's colour, stated only when enough of the target's pixels show that
    colour under the renderer's Lambert shading (fixed-colour parts such as glass do not count);
  * *material*: the scene graph's material (materials are not rendered apart, so the target being
    in view, with at least `min_anchor_pixels`, is what makes it visible); "wood" is written "wooden";
  * *size*: "large" / "small" when the object's volume lies in the top / bottom quarter of its
    category's size range (the only others of its category a viewer can compare it with: Stage 1
    keeps targets whose category is unique in view), with the target in view as for materials;
  * *left_of / right_of*: from the viewer, the target's pixel centroid lies at least
    `lateral_margin` of the frame width to that side of the anchor's, and the footprint centres'
    bearings agree;
  * *in_front_of / behind*: the target's footprint centre is at least `depth_margin` metres nearer /
    farther along the optical axis than the anchor's, and their pixel columns overlap (one is seen
    before the other);
  * *next_to*: footprints (oriented rectangles on the floor) apart by more than 0 and at most
    `next_to_gap` metres; *on*: the target stands on the anchor (its bottom at the anchor's top,
    footprints overlapping);
  * *through_doorway*: the target is in another room than the agent, a doorway joins the two rooms,
    its header is in view, and the target's pixel centroid lies within the header's columns;
  * *in_room*: the target's room kind ("in the kitchen").
- `ChatEnricher` sends Move-to-Anything's system and user prompts (verbatim from A.2) with the first frame to
  any OpenAI-compatible endpoint (`navmem.data.chat`) and checks the reply with `rule_violation`.

`rule_violation` holds Move-to-Anything's hard rules: one sentence, the same target (the first object
category the sentence names is the target's), no uncertainty words, not "I can't move to there".
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from navmem.data.chat import ChatClient, ChatSettings, system_message, user_message
from navmem.data.pipelines.scene_facts import (
    camera_coords,
    colour_pixels,
    doorway_header,
    footprint_gap,
    pixel_counts,
    size_class,
    vertical_range,
)
from navmem.errors import NavmemError
from navmem.scene.categories import CATEGORIES, MATERIALS
from navmem.scene.house import SceneObject
from navmem.sim.base import AgentState, SceneGraph
from navmem.tasks.goals import EXCLUDED_CATEGORIES

UNCERTAINTY_WORDS: tuple[str, ...] = (
    "maybe", "probably", "possibly", "perhaps", "around", "approximately", "roughly", "about", "seems",
    "seem", "seemingly", "appears", "appear", "apparently", "likely", "might", "may", "could", "somewhat",
    "presumably", "guess", "unclear", "uncertain", "i think", "not sure", "sort of", "kind of",
)
CANT_MOVE = "i cant move to there"  # Move-to-Anything's refusal, normalised (A.2 writes it with and without the apostrophe)
MATERIAL_WORDS: dict[str, str] = {m: ("wooden" if m == "wood" else m) for m in MATERIALS}
SIZE_WORDS = ("large", "small")
RELATION_PHRASES: dict[str, str] = {
    "left_of": "to the left of the {a}", "right_of": "to the right of the {a}", "in_front_of": "in front of the {a}",
    "behind": "behind the {a}", "next_to": "next to the {a}", "on": "on the {a}",
    "through_doorway": "through the doorway", "in_room": "in the {a}",
}
ATTRIBUTE_KINDS = ("size", "colour", "material")
STYLES = ("base", "attribute", "spatial", "combined")

# Move-to-Anything's prompts (Appendix A.2), word for word; {base} is the Stage-1 instruction.
SYSTEM_PROMPT = (
    "You are a precise instruction rewriter for a mobile robot. You receive: (1) a base movement instruction "
    "string, (2) an image. Output exactly ONE short, executable movement command that keeps the same target "
    "and intent as the base instruction, and, when possible, enrich it using ONLY details clearly observed in "
    "the image.\n"
    "Hard rules:\n"
    "- The final command must remain aligned with the original target (do not change what to move).\n"
    "- Do NOT invent or guess details that are not visible in the image.\n"
    "- Avoid uncertainty words (e.g., maybe, probably, around, approximately, seems).\n"
    "- Output exactly one sentence, no explanations, no lists.\n"
    "- If the target object is NOT visible anywhere in the image, output exactly: I can't move to there\n"
    "- If the target object IS visible but you cannot confidently add details, output the base instruction "
    "unchanged.\n"
    "Description styles (choose based on what is visible):\n"
    "- Spatial relation: use clear relative positions with salient anchors (e.g., left/right/front/behind: "
    "\u201cmove to the chair to the left of the table\u201d).\n"
    "- Semantic attributes: use clear attributes like color/material/type (e.g., \u201cmove to the green sofa\u201d).\n"
    "Pick the style that yields the most explicit single-sentence command; if both are obvious and concise, "
    "you may combine them briefly."
)
USER_PROMPT = (
    "Base instruction: {base}\n"
    "Using ONLY what is visible in the image, produce ONE precise, executable command that preserves the same "
    "target. Prefer either a spatial-relation description or a semantic-attribute description based on what is "
    "clearly visible. If the target object is not visible at all, reply exactly: i cant move to there. If the "
    "target object is visible but you cannot confidently add details, repeat the base instruction unchanged."
)


@dataclass(frozen=True)
class Claim:
    """One fact a sentence states about its target: an attribute value, or a relation to an anchor object."""

    kind: str  # "colour" | "material" | "size" | a key of RELATION_PHRASES
    object_id: int  # the target
    value: str = ""  # colour name, material, "large"/"small", room kind; "" for relations
    anchor_id: int = -1  # relations: the anchor's instance id (through_doorway: the doorway's header)


@dataclass(frozen=True)
class Enrichment:
    """An accepted sentence, the claims it makes (empty for chat replies), and how it was made."""

    sentence: str
    claims: tuple[Claim, ...] = ()
    style: str = "base"
    source: str = "ground_truth"


@dataclass(frozen=True)
class Rejection:
    """A segment the enricher refuses, with a named reason and a detail for logs."""

    reason: str
    detail: str = ""


@dataclass(frozen=True)
class View:
    """What an enricher sees: a segment's first frame, its pose and target."""

    episode_id: str
    segment: int
    base_instruction: str
    target_id: int
    scene: SceneGraph  # the simulator's `scene_graph()`
    state: AgentState
    rgb: np.ndarray  # (H, W, 3) uint8
    semantic: np.ndarray  # (H, W) int32 ids, -1 = nothing

    @property
    def target(self) -> SceneObject:
        """The target object."""
        return self.scene.object(self.target_id)


class Enricher(Protocol):
    """Stage 2: a segment's view to one sentence, or a rejection."""

    def enrich(self, view: View, rng: np.random.Generator) -> Enrichment | Rejection:
        """The enriched sentence for `view` (`rng` drives any choice, so results are reproducible)."""
        ...


# ----------------------------------------------------------------------------------- the hard rules
def normalise_sentence(text: str) -> str:
    """Strip whitespace, wrapping quotes and the final full stop; lower-case the first letter."""
    s = text.strip().strip("\"'`\u201c\u201d\u2018\u2019").strip()
    s = s.rstrip(".!").rstrip()
    return s[:1].lower() + s[1:]


def category_mentions(sentence: str) -> list[tuple[int, str]]:
    """(position, category) of every object category named in `sentence`, in order; longest name wins."""
    low = sentence.lower()
    found: list[tuple[int, int, str]] = []
    for name in sorted(CATEGORIES, key=len, reverse=True):
        for m in re.finditer(rf"\b{re.escape(name)}\b", low):
            if not any(a < m.end() and m.start() < b for a, b, _ in found):
                found.append((m.start(), m.end(), name))
    return [(a, name) for a, _, name in sorted(found)]


def rule_violation(text: str, target_category: str) -> str | None:
    """Move-to-Anything's hard rule a reply breaks ("empty", "cannot move there", ...), or None if it keeps them all."""
    s = normalise_sentence(text)
    if not s:
        return "empty"
    if re.sub(r"[^a-z ]", "", s.lower()).split() == CANT_MOVE.split():
        return "cannot move there"
    # "..., then ..." is two commands: composition (Stage 3) is ours to do, not the rewriter's
    if "\n" in s or re.search(r"[.!?;]\s+\S", s) or re.match(r"^\s*(?:[-*\u2022]|\d+[.)])\s", s) \
            or re.search(r"\bthen\b", s.lower()):
        return "several sentences"
    low = " " + re.sub(r"[^a-z' ]", " ", s.lower()) + " "
    if any(f" {w} " in low for w in UNCERTAINTY_WORDS):
        return "uncertainty word"
    mentions = category_mentions(s)
    if not mentions or mentions[0][1] != target_category:
        return "other target"
    return None


@dataclass(frozen=True)
class GroundTruthConfig:
    """Thresholds and style mix of the ground-truth enricher (module docstring)."""

    min_anchor_pixels: int = 12
    min_colour_share: float = 0.3  # of the target's pixels that must show its colour
    lateral_margin: float = 0.12  # of the frame width
    depth_margin: float = 1.0  # metres
    next_to_gap: float = 0.5  # metres
    style_weights: tuple[float, float, float, float] = (0.1, 0.35, 0.3, 0.25)  # base, attribute, spatial, combined


@dataclass
class Facts:
    """What a view supports about its target: attribute claims by kind, relation claims with their anchor phrase."""

    attributes: dict[str, Claim] = field(default_factory=dict)
    relations: list[tuple[Claim, str]] = field(default_factory=list)  # claim, anchor phrase


class GroundTruthEnricher:
    """Sentences from the scene graph, stating only what the view shows (module docstring)."""

    def __init__(self, config: GroundTruthConfig = GroundTruthConfig()) -> None:
        """Keep the thresholds."""
        if len(config.style_weights) != len(STYLES) or min(config.style_weights) < 0 or sum(config.style_weights) <= 0:
            raise NavmemError(f"style_weights {config.style_weights} must be {len(STYLES)} non-negative weights")
        self.config = config

    def facts(self, view: View) -> Facts:
        """Every attribute and relation the view supports for its target."""
        cfg, house, target = self.config, view.scene, view.target
        counts = pixel_counts(view.semantic)
        tmask = view.semantic == target.instance_id
        if not tmask.any():
            return Facts()
        out = Facts()
        tid = target.instance_id
        if colour_pixels(view.rgb, tmask, target.color_name) >= max(cfg.min_anchor_pixels, cfg.min_colour_share * tmask.sum()):
            out.attributes["colour"] = Claim("colour", tid, target.color_name)
        # material and size are not rendered apart: a target seen as a few pixels does not show them
        if tmask.sum() >= cfg.min_anchor_pixels and target.material_name in MATERIAL_WORDS:
            out.attributes["material"] = Claim("material", tid, target.material_name)
        if tmask.sum() >= cfg.min_anchor_pixels and size_class(target):
            out.attributes["size"] = Claim("size", tid, size_class(target))
        width = view.semantic.shape[1]
        cols = np.nonzero(tmask)[1]
        t_centroid, t_span = float(cols.mean()), set(np.unique(cols).tolist())
        t_side, t_ahead = camera_coords(view.state, target.position)
        visible = [house.object(i) for i in counts if counts[i] >= cfg.min_anchor_pixels]
        informative = [o for o in visible if o.category not in EXCLUDED_CATEGORIES]
        per_cat: dict[str, int] = {}
        for o in informative:
            per_cat[o.category] = per_cat.get(o.category, 0) + 1
        all_cats = [house.object(i).category for i in counts]
        for a in informative:
            # an anchor must be named unambiguously: the only one of its category anywhere in the frame
            if a.instance_id == tid or per_cat[a.category] != 1 or all_cats.count(a.category) != 1:
                continue
            acols = np.nonzero(view.semantic == a.instance_id)[1]
            a_side, a_ahead = camera_coords(view.state, a.position)
            shift = (float(acols.mean()) - t_centroid) / width
            bearing = t_side / max(t_ahead, 1e-3) - a_side / max(a_ahead, 1e-3)
            if shift >= cfg.lateral_margin and bearing < 0:
                out.relations.append((Claim("left_of", tid, "", a.instance_id), a.category))
            if shift <= -cfg.lateral_margin and bearing > 0:
                out.relations.append((Claim("right_of", tid, "", a.instance_id), a.category))
            if t_span & set(np.unique(acols).tolist()):
                if t_ahead <= a_ahead - cfg.depth_margin:
                    out.relations.append((Claim("in_front_of", tid, "", a.instance_id), a.category))
                if t_ahead >= a_ahead + cfg.depth_margin:
                    out.relations.append((Claim("behind", tid, "", a.instance_id), a.category))
            gap = footprint_gap(target, a)
            if 0.0 < gap <= cfg.next_to_gap:
                out.relations.append((Claim("next_to", tid, "", a.instance_id), a.category))
            if gap == 0.0 and abs(vertical_range(target)[0] - vertical_range(a)[1]) < 0.05:
                out.relations.append((Claim("on", tid, "", a.instance_id), a.category))
        here = house.room_at(view.state.position[0], view.state.position[2])
        if here is not None and target.room_id >= 0 and here.room_id != target.room_id:
            for hid in doorway_header(house, here.room_id, target.room_id):
                hcols = np.nonzero(view.semantic == hid)[1]
                if counts.get(hid, 0) >= cfg.min_anchor_pixels and hcols.min() <= t_centroid <= hcols.max():
                    out.relations.append((Claim("through_doorway", tid, "", hid), ""))
                    break
        room = next((r for r in house.rooms if r.room_id == target.room_id), None)
        if room is not None:
            out.relations.append((Claim("in_room", tid, room.kind), room.kind))
        return out

    def enrich(self, view: View, rng: np.random.Generator) -> Enrichment | Rejection:
        """A sentence in a style drawn from what the view supports (module docstring)."""
        target = view.target
        if not (view.semantic == target.instance_id).any():
            return Rejection("target not in view", f"object {target.instance_id} has no pixel in the first frame")
        facts = self.facts(view)
        weights = np.array(self.config.style_weights, dtype=np.float64)
        weights[STYLES.index("attribute")] *= bool(facts.attributes)
        weights[STYLES.index("spatial")] *= bool(facts.relations)
        weights[STYLES.index("combined")] *= bool(facts.attributes and facts.relations)
        if weights.sum() <= 0:
            weights[0] = 1.0
        style = STYLES[int(rng.choice(len(STYLES), p=weights / weights.sum()))]
        claims: list[Claim] = []
        if style in ("attribute", "combined"):
            kinds = sorted(facts.attributes, key=ATTRIBUTE_KINDS.index)
            n = 1 if style == "combined" or len(kinds) == 1 else int(rng.integers(1, 3))
            chosen = sorted(rng.choice(len(kinds), size=n, replace=False).tolist())
            claims += [facts.attributes[kinds[i]] for i in chosen]
        relation = ""
        if style in ("spatial", "combined"):
            claim, anchor = facts.relations[int(rng.integers(len(facts.relations)))]
            claims.append(claim)
            relation = " " + RELATION_PHRASES[claim.kind].format(a=anchor)
        words = [MATERIAL_WORDS[c.value] if c.kind == "material" else c.value for c in claims if c.kind in ATTRIBUTE_KINDS]
        sentence = " ".join(["move to the", *words, target.category]) + relation
        return Enrichment(sentence, tuple(claims), style, "ground_truth")


class ChatEnricher:
    """Move-to-Anything's MLLM rewriter over any OpenAI-compatible endpoint, its replies checked by `rule_violation`."""

    def __init__(self, settings: ChatSettings, client: ChatClient | None = None) -> None:
        """Use `client` if given (tests inject one), else build one from `settings`."""
        self.client = client or ChatClient(settings)

    @staticmethod
    def messages(view: View) -> list[dict]:
        """The request: Move-to-Anything's system prompt, then the user prompt with the first frame attached."""
        return [system_message(SYSTEM_PROMPT), user_message(USER_PROMPT.format(base=view.base_instruction), [view.rgb])]

    def enrich(self, view: View, rng: np.random.Generator) -> Enrichment | Rejection:
        """Ask the model (or the cache); reject replies that break the hard rules, with the rule's name."""
        reply = self.client.complete(self.messages(view), key=f"{view.episode_id}_{view.segment}")
        reason = rule_violation(reply.text, view.target.category)
        if reason is not None:
            return Rejection(reason, reply.text.strip()[:200])
        return Enrichment(normalise_sentence(reply.text), (), "chat", "chat")

    def close(self) -> None:
        """Close the HTTP client."""
        self.client.close()
