"""Navigation prompts and answers: the seed's sequence, tokenised segment by segment, and the parser.

Sequence (AstraNav-Memory, "Overall Architecture"), in Qwen2.5-VL's chat layout:

    <|im_start|>system\\n{SYS}<|im_end|>\\n<|im_start|>user\\nInstruction: {INSTR}\\n     ← prefix
    {pose P_t}<|vision_start|><|image_pad|>×T<|vision_end|>\\n                           ← one per frame
    {QUESTION}<|im_end|>\\n<|im_start|>assistant\\n                                       ← suffix
    {answer}<|im_end|>                                                                   ← training only

Every segment boundary sits after a newline or a special token, so tokenising the segments one by
one gives the same ids as tokenising the whole string (Qwen2's pre-tokeniser never merges across
them) — the streaming memory appends them piece by piece. For lifelong episodes whose instruction
changes, the prefix may omit it and the suffix carry the current one (`query_suffix_ids`).

2-D map convention (poses in prompts and `<coordinate>` answers): metres in the **world xz plane**,
**x = world x, y = world z** (Habitat's world frame: y up, heading 0 looks along −z, so "ahead" at
heading 0 is decreasing map y). Poses print the heading in whole degrees, the yaw about +y (turning
left increases it), as in `navmem.sim.base`. `world_to_map` / `map_to_world` convert.

Answers: `<coordinate>x, y</coordinate>` naming the next frontier or the target, e.g.
"The next frontier is at <coordinate>1.25, -3.50</coordinate>." `parse_coordinate` never raises: it
returns a `ParsedCoordinate` or a `ParseFailure` with a typed reason.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch loads lazily: data pipelines format answers without paying its import
    from torch import LongTensor

from navmem.errors import NavmemError
from navmem.sim.base import AgentState

IGNORE_INDEX = -100
DEFAULT_SYSTEM = (
    "You are a navigation agent in an indoor environment. You see a sequence of camera frames, each "
    "preceded by its pose on the 2-D map (x, y in metres, heading in degrees)."
)
DEFAULT_QUESTION = (
    "Where should you go next? Answer with the next frontier to explore, or the target if you have "
    "seen it, as <coordinate>x, y</coordinate>."
)
OPEN_TAG, CLOSE_TAG = "<coordinate>", "</coordinate>"
DEFAULT_MAX_ABS = 1000.0  # metres; anything farther is garbage, not a house

Pose = AgentState | tuple[Sequence[float], float]


# ----------------------------------------------------------------------------------- convention
def world_to_map(position: Sequence[float]) -> tuple[float, float]:
    """World (x, y, z) → map (x, y) = (world x, world z)."""
    return float(position[0]), float(position[2])


def map_to_world(x: float, y: float, height: float = 0.0) -> tuple[float, float, float]:
    """Map (x, y) → world (x, height, y)."""
    return float(x), float(height), float(y)


def format_pose(position: Sequence[float], heading: float) -> str:
    """A pose as prompt text: 'pose x=1.25 y=-3.50 heading=90' (map frame, degrees in [0, 360))."""
    x, y = world_to_map(position)
    deg = int(round(math.degrees(heading))) % 360
    return f"pose x={_num(x)} y={_num(y)} heading={deg}"


def format_coordinate(x: float, y: float) -> str:
    """'<coordinate>x, y</coordinate>' with two decimals (centimetres)."""
    return f"{OPEN_TAG}{_num(x)}, {_num(y)}{CLOSE_TAG}"


def format_answer(kind: str, x: float, y: float) -> str:
    """The training answer: 'The next frontier is at <coordinate>…</coordinate>.' or '…target…'."""
    if kind not in ("frontier", "target"):
        raise NavmemError(f"answer kind {kind!r} must be 'frontier' or 'target'")
    subject = "The next frontier" if kind == "frontier" else "The target"
    return f"{subject} is at {format_coordinate(x, y)}."


def _num(v: float) -> str:
    s = f"{v:.2f}"
    return "0.00" if s == "-0.00" else s


# ----------------------------------------------------------------------------------- segments
def _encode(tokenizer: Any, text: str) -> list[int]:
    return list(tokenizer(text, add_special_tokens=False)["input_ids"])


def prompt_prefix_text(instruction: str | None, system: str = DEFAULT_SYSTEM) -> str:
    """System turn and the start of the user turn (with the instruction when given)."""
    text = f"<|im_start|>system\n{system}<|im_end|>\n<|im_start|>user\n"
    return text + (f"Instruction: {instruction}\n" if instruction else "")


def frame_segment_text(pose_text: str, tokens_per_frame: int) -> str:
    """One memory entry: pose text, then the frame's `tokens_per_frame` image placeholders."""
    if tokens_per_frame < 1:
        raise NavmemError(f"tokens_per_frame must be >= 1, got {tokens_per_frame}")
    return f"{pose_text}<|vision_start|>{'<|image_pad|>' * tokens_per_frame}<|vision_end|>\n"


def query_suffix_text(question: str = DEFAULT_QUESTION, instruction: str | None = None) -> str:
    """The question (optionally preceded by the current instruction) and the assistant turn's start."""
    lead = f"Instruction: {instruction}\n" if instruction else ""
    return f"{lead}{question}<|im_end|>\n<|im_start|>assistant\n"


def prompt_prefix_ids(tokenizer: Any, instruction: str | None, system: str = DEFAULT_SYSTEM) -> list[int]:
    """Token ids of `prompt_prefix_text`."""
    return _encode(tokenizer, prompt_prefix_text(instruction, system))


def frame_segment_ids(tokenizer: Any, pose: Pose | str, tokens_per_frame: int) -> list[int]:
    """Token ids of one (pose, frame) segment; `pose` is an AgentState, (position, heading) or text."""
    return _encode(tokenizer, frame_segment_text(_pose_text(pose), tokens_per_frame))


def query_suffix_ids(tokenizer: Any, question: str = DEFAULT_QUESTION, instruction: str | None = None) -> list[int]:
    """Token ids of `query_suffix_text`."""
    return _encode(tokenizer, query_suffix_text(question, instruction))


def answer_ids(tokenizer: Any, answer: str) -> list[int]:
    """Token ids of the answer followed by `<|im_end|>` (the model learns to stop)."""
    return _encode(tokenizer, f"{answer}<|im_end|>")


def _pose_text(pose: Pose | str) -> str:
    if isinstance(pose, str):
        return pose
    if isinstance(pose, AgentState):
        return format_pose(pose.position, pose.heading)
    try:
        position, heading = pose
        return format_pose(position, float(heading))
    except (TypeError, ValueError, IndexError) as exc:
        raise NavmemError(f"pose {pose!r} is not an AgentState, (position, heading) or text") from exc


@dataclass(frozen=True)
class NavPrompt:
    """A whole tokenised prompt; `labels` is -100 everywhere but the answer (None without one)."""

    input_ids: LongTensor
    labels: LongTensor | None
    num_frames: int


def build_navigation_prompt(
    tokenizer: Any,
    instruction: str,
    poses: Sequence[Pose | str],
    tokens_per_frame: int,
    answer: str | None = None,
    system: str = DEFAULT_SYSTEM,
    question: str = DEFAULT_QUESTION,
) -> NavPrompt:
    """The seed's sequence for `len(poses)` frames; with `answer`, training labels mask all else."""
    import torch

    ids = prompt_prefix_ids(tokenizer, instruction, system)
    for pose in poses:
        ids += frame_segment_ids(tokenizer, pose, tokens_per_frame)
    ids += query_suffix_ids(tokenizer, question)
    labels = None
    if answer is not None:
        ans = answer_ids(tokenizer, answer)
        labels = torch.tensor([IGNORE_INDEX] * len(ids) + ans, dtype=torch.long)
        ids += ans
    return NavPrompt(torch.tensor(ids, dtype=torch.long), labels, len(poses))


# ----------------------------------------------------------------------------------- parsing
class FailureReason(str, Enum):
    """Why an answer did not parse."""

    NOT_TEXT = "not_text"
    NO_TAG = "no_tag"
    UNBALANCED_TAGS = "unbalanced_tags"
    MULTIPLE_TAGS = "multiple_tags"
    WRONG_ARITY = "wrong_arity"
    BAD_NUMBER = "bad_number"
    OUT_OF_RANGE = "out_of_range"


@dataclass(frozen=True)
class ParsedCoordinate:
    """A parsed answer: map (x, y) in metres and what it names ('frontier', 'target' or None)."""

    x: float
    y: float
    kind: str | None
    text: str

    @property
    def ok(self) -> bool:
        """Always True; lets callers branch on `.ok` without isinstance."""
        return True


@dataclass(frozen=True)
class ParseFailure:
    """An unparseable answer with a typed reason and a human message."""

    reason: FailureReason
    message: str
    text: str

    @property
    def ok(self) -> bool:
        """Always False."""
        return False


_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")


def parse_coordinate(text: object, max_abs: float = DEFAULT_MAX_ABS) -> ParsedCoordinate | ParseFailure:
    """Parse exactly one `<coordinate>x, y</coordinate>` from model output; never raises."""
    try:
        return _parse(text, max_abs)
    except Exception as exc:  # the contract is "never raises": any surprise becomes a failure
        return ParseFailure(FailureReason.NOT_TEXT, f"unexpected parser error: {exc!r}", str(text)[:200])


def _parse(text: object, max_abs: float) -> ParsedCoordinate | ParseFailure:
    if not isinstance(text, str):
        return ParseFailure(FailureReason.NOT_TEXT, f"answer is {type(text).__name__}, not text", repr(text)[:200])
    opens, closes = text.count(OPEN_TAG), text.count(CLOSE_TAG)
    if opens == 0 and closes == 0:
        return ParseFailure(FailureReason.NO_TAG, "no <coordinate> tag", text)
    if opens != closes:
        return ParseFailure(FailureReason.UNBALANCED_TAGS, f"{opens} opening vs {closes} closing tags", text)
    if opens > 1:
        return ParseFailure(FailureReason.MULTIPLE_TAGS, f"{opens} coordinate tags; expected one", text)
    start = text.index(OPEN_TAG) + len(OPEN_TAG)
    end = text.find(CLOSE_TAG)
    if end < start:
        return ParseFailure(FailureReason.UNBALANCED_TAGS, "closing tag before opening tag", text)
    body = text[start:end].strip()
    if len(body) >= 2 and (body[0], body[-1]) in (("(", ")"), ("[", "]")):
        body = body[1:-1]
    parts = [p.strip() for p in body.split(",")]
    if len(parts) != 2:
        return ParseFailure(FailureReason.WRONG_ARITY, f"{len(parts)} values in {body!r}; expected 'x, y'", text)
    values = []
    for part in parts:
        if not _NUMBER.fullmatch(part):
            return ParseFailure(FailureReason.BAD_NUMBER, f"{part!r} is not a number", text)
        value = float(part)
        if not math.isfinite(value) or abs(value) > max_abs:
            return ParseFailure(FailureReason.OUT_OF_RANGE, f"{part} is beyond ±{max_abs:g} m", text)
        values.append(value)
    before = text[: text.index(OPEN_TAG)].lower()
    kind = "target" if "target" in before else "frontier" if "frontier" in before else None
    return ParsedCoordinate(values[0], values[1], kind, text)
