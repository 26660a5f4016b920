"""The hierarchical-memory policy's own settings (the LLaVA-OneVision architecture is a separate config).

Move-to-Anything (§4.1–4.2) keeps two memories next to the instruction:

* **short-term** (`<image>`): the current frame and the last `window` (W) frames, each through the
  vision tower, the projector and LLaVA-OneVision's stock 2×2 pooling (196 tokens a frame at 384²);
* the W previous short-term frames can be pooled further, to a `history_grid`² grid each (0: the
  current frame's grid), as LLaVA-Video pools its video frames: the current frame keeps its detail
  (the auxiliary heads read it), the frames before it cost the language model fewer tokens;
* **long-term** (`<history>`): every older frame globally pooled into one per-frame feature (or a
  `slot_grid`² grid of them), grouped in order into at most `num_slots` groups, each slot an MLP of
  its group's mean (`aggregator="mean_mlp"`), or the group's last frame as it is (`"none"`,
  Move-to-Anything's "N/A" ablation).

**What M counts.** Move-to-Anything's "M = 1568" (= 8 × 196, a short-term window's worth of tokens) does not
say whether M counts slots or tokens. `long_term_unit` picks the reading: `"slots"` — M slots of
`slot_grid`² tokens each; `"tokens"` — M tokens in all, so M // `slot_grid`² slots. With global
pooling (`slot_grid=1`, Move-to-Anything's "globally pooled into a per-frame feature") a slot is one token and
the readings coincide; they differ for `slot_grid > 1`. **The default is `"slots"` with
`slot_grid=1`**: the literal reading of "a fixed number of long-term memory slots (M)".

**Temporal and segment embeddings** (x + E_time[t] + E_seg[s]): t counts back from the current frame —
short-term frame of age a (0 = current) gets t = a, long-term slot j (0 = newest) gets t = W + 1 + j —
so the table is bounded (W + 1 + slots rows) however long the episode; s is 0 for short-term, 1 for
long-term tokens. The newline token LLaVA-OneVision appends after the short-term frames is a separator,
not a frame's token, and gets neither.

**Auxiliary target head** (training only; `aux_target_bins` > 0): a linear head on the same last
hidden state as the action logits classifies where the goal object is in the current frame — not
in view, or in which of `aux_target_bins` equal column bins its pixels' mean lies — from the
simulator's instance masks (`navmem.sim.semantic_labels.target_view`), weighted by `aux_weight` in the
loss. A random vision tower gets a dense grounding signal from it ("which of the things in view does
the instruction name, and where") that the sparse action labels give only indirectly. Inference
never reads it.

**Auxiliary semantic head** (training only; `aux_semantic_weight` > 0): a linear head on each
current-frame visual token, before the language model, classifies the semantic class (nothing, one
of the house generator's furniture categories, wall, door, floor, ceiling) that dominates the
token's cell (`navmem.sim.semantic_labels.category_grid`). It teaches a random tower what things look
like with a label per token rather than one per frame. With `aux_semantic_tied` the classes are
scored against the LM's own word embeddings of their names, which puts a visual token and the word
that names it in one space.

The answer is one of the four actions, read from the logits of four single-token words at the
assistant's first position, in `navmem.sim.base.Action` order (STOP, MOVE_FORWARD, TURN_LEFT,
TURN_RIGHT), so label k is `int(Action)`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from navmem.errors import NavmemError

AGGREGATORS = ("mean_mlp", "none")
LONG_TERM_UNITS = ("slots", "tokens")
# One word per navmem Action, in Action's numbering (STOP=0, MOVE_FORWARD=1, TURN_LEFT=2, TURN_RIGHT=3).
ACTION_WORDS = ("stop", "forward", "left", "right")
SYSTEM_PROMPT = "You are a helpful assistant."
TASK_TEXT = "You are a robot navigating a house. Instruction: "
QUESTION_TEXT = "Choose the next action: stop, forward, left or right."


@dataclass(frozen=True)
class HierMemConfig:
    """Memory layout, embeddings, trainable parts and prompt words of the hierarchical-memory policy."""

    window: int = 8  # W: previous frames kept in full next to the current one
    long_term: int = 1568  # M, in `long_term_unit`s
    long_term_unit: str = "slots"  # "slots" | "tokens" (see module doc; the default reads M as slots)
    slot_grid: int = 1  # per-frame pooling grid side for long-term features: 1 = global pooling
    history_grid: int = 0  # grid side of the W previous short-term frames, at most; 0 = the current frame's
    aggregator: str = "mean_mlp"  # "mean_mlp" (Move-to-Anything's) | "none" (the "N/A" ablation)
    temporal_embedding: bool = True
    segment_embedding: bool = True
    frame_size: int = 384  # square input side; must equal the vision tower's image_size
    # the tower's normalisation of frames in [0, 1] (SigLIP's published one; a pretrained tower's own)
    image_mean: tuple[float, ...] = (0.5, 0.5, 0.5)
    image_std: tuple[float, ...] = (0.5, 0.5, 0.5)
    train_vision_tower: bool = False  # Move-to-Anything freezes SigLIP; tiny random towers must be trained
    train_projector: bool = True
    train_language_model: bool = True
    action_words: tuple[str, ...] = ACTION_WORDS
    system_prompt: str = SYSTEM_PROMPT
    task_text: str = TASK_TEXT
    question_text: str = QUESTION_TEXT
    aux_target_bins: int = 0  # 0: no auxiliary target head (module doc)
    aux_weight: float = 0.5
    aux_semantic_weight: float = 0.0  # 0: no auxiliary semantic head (module doc)
    aux_semantic_tied: bool = False  # classify by the class names' own word embeddings (parts.SemanticHead)

    def __post_init__(self) -> None:
        """Refuse impossible settings with a one-line message naming the field."""
        for name in ("window", "long_term", "aux_target_bins", "history_grid"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise NavmemError(f"hiermem config: {name} must be an int >= 0, got {value!r}")
        if not isinstance(self.slot_grid, int) or self.slot_grid < 1:
            raise NavmemError(f"hiermem config: slot_grid must be an int >= 1, got {self.slot_grid!r}")
        if self.long_term_unit not in LONG_TERM_UNITS:
            raise NavmemError(
                f"hiermem config: long_term_unit must be one of {LONG_TERM_UNITS}, got {self.long_term_unit!r}"
            )
        if self.aggregator not in AGGREGATORS:
            raise NavmemError(f"hiermem config: aggregator must be one of {AGGREGATORS}, got {self.aggregator!r}")
        if not isinstance(self.frame_size, int) or self.frame_size < 1:
            raise NavmemError(f"hiermem config: frame_size must be an int >= 1, got {self.frame_size!r}")
        for name in ("aux_weight", "aux_semantic_weight"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0.0 <= float(value) < float("inf"):
                raise NavmemError(f"hiermem config: {name} must be a number >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("image_mean", "image_std"):
            value = getattr(self, name)
            try:
                numbers = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                numbers = ()
            if len(numbers) != 3 or (name == "image_std" and min(numbers) <= 0):
                raise NavmemError(f"hiermem config: {name} must be 3 numbers (std > 0), got {value!r}")
            object.__setattr__(self, name, numbers)
        words = tuple(self.action_words)
        if len(words) != 4 or len(set(words)) != 4 or not all(isinstance(w, str) and w for w in words):
            raise NavmemError(f"hiermem config: action_words must be 4 distinct words, got {self.action_words!r}")
        object.__setattr__(self, "action_words", words)

    @property
    def semantic_classes(self) -> int:
        """Classes of the auxiliary semantic head (`navmem.sim.semantic_labels.SEMANTIC_CLASSES`)."""
        from navmem.sim.semantic_labels import SEMANTIC_CLASSES

        return len(SEMANTIC_CLASSES)

    @property
    def num_slots(self) -> int:
        """Long-term slots at most: M, or M // slot_grid² when M counts tokens."""
        if self.long_term_unit == "slots":
            return self.long_term
        return self.long_term // (self.slot_grid * self.slot_grid)

    @property
    def slot_tokens(self) -> int:
        """Tokens a long-term slot holds."""
        return self.slot_grid * self.slot_grid

    @property
    def time_table_size(self) -> int:
        """Rows of E_time: W + 1 short-term ages, then one per long-term slot."""
        return self.window + 1 + self.num_slots

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (tuples become lists)."""
        out = dataclasses.asdict(self)
        for name in ("action_words", "image_mean", "image_std"):
            out[name] = list(getattr(self, name))
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "hiermem config") -> HierMemConfig:
        """The config from `to_dict()` output; NavmemError naming an unknown or mistyped field."""
        if not isinstance(data, dict):
            raise NavmemError(f"{where}: expected an object, got {type(data).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise NavmemError(f"{where}: unknown field {unknown[0]!r}")
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            default = getattr(cls, key, None)
            if key == "action_words":
                if not isinstance(value, (list, tuple)):
                    raise NavmemError(f"{where}: action_words must be a list of 4 words, got {value!r}")
                value = tuple(value)
            elif key in ("image_mean", "image_std"):
                if not isinstance(value, (list, tuple)):
                    raise NavmemError(f"{where}: {key} must be a list of 3 numbers, got {value!r}")
                value = tuple(value)
            elif isinstance(default, bool) and not isinstance(value, bool):
                raise NavmemError(f"{where}: {key} must be true or false, got {value!r}")
            elif isinstance(default, int) and not isinstance(default, bool) and (
                not isinstance(value, int) or isinstance(value, bool)
            ):
                raise NavmemError(f"{where}: {key} must be an int, got {value!r}")
            elif isinstance(default, str) and not isinstance(value, str):
                raise NavmemError(f"{where}: {key} must be a string, got {value!r}")
            kwargs[key] = value
        return cls(**kwargs)

    def replace(self, **changes: Any) -> HierMemConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
