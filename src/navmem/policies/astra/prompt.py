"""Navigation prompts in Qwen2.5-VL's chat layout: AstraNav-Memory's sequence, tokenised segment by segment.

Sequence (AstraNav-Memory, "Overall Architecture"), in Qwen2.5-VL's chat layout:

    <|im_start|>system\\n{SYS}<|im_end|>\\n<|im_start|>user\\nInstruction: {INSTR}\\n     ← prefix
    {pose P_t}<|vision_start|><|image_pad|>×T<|vision_end|>\\n                           ← one per frame
    {QUESTION}<|im_end|>\\n<|im_start|>assistant\\n                                       ← suffix
    {answer}<|im_end|>                                                                   ← training only

Every segment boundary sits after a newline or a special token, so tokenising the segments one by
one gives the same ids as tokenising the whole string (Qwen2's pre-tokeniser never merges across
them) — the streaming memory appends them piece by piece. For lifelong episodes whose instruction
changes, the prefix may omit it and the suffix carry the current one (`query_suffix_ids`).

Poses are in the map convention of `navmem.policies.coordinates` (x = world x, y = world z) and print
the heading in whole degrees, the yaw about +y (turning left increases it), as in `navmem.sim.base`.
The answer format and its parser are model-agnostic and live there too.

**Candidate frontiers** (optional, as the released code prompts a decision): the suffix may list the
decision's frontiers by their map coordinates, nearest first, before the question; the answer then
names one of them (or the target). Training samples list the frontiers their pipeline recorded, the
agent those of its own map (`OccupancyMap.frontier_centres`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch loads lazily: building prompt text never pays its import
    from torch import LongTensor

from navmem.errors import NavmemError
from navmem.policies.coordinates import format_number, world_to_map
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
# The label prompts give an image goal (GOAT's third kind) in place of a pose.
GOAL_IMAGE_TEXT = "goal image"

Pose = AgentState | tuple[Sequence[float], float]


def format_pose(position: Sequence[float], heading: float) -> str:
    """A pose as prompt text: 'pose x=1.25 y=-3.50 heading=90' (map frame, degrees in [0, 360))."""
    x, y = world_to_map(position)
    deg = int(round(math.degrees(heading))) % 360
    return f"pose x={format_number(x)} y={format_number(y)} heading={deg}"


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


def frontier_list_text(frontiers: Sequence[Sequence[float]]) -> str:
    """'Frontiers: (1.25, -3.50); (0.75, 2.00)\n' for map (x, y) points; '' for none."""
    if not frontiers:
        return ""
    items = "; ".join(f"({format_number(float(x))}, {format_number(float(y))})" for x, y in frontiers)
    return f"Frontiers: {items}\n"


def query_suffix_text(question: str = DEFAULT_QUESTION, instruction: str | None = None,
                      frontiers: Sequence[Sequence[float]] | None = None) -> str:
    """The question (optionally preceded by the current instruction and the candidate frontiers) and
    the assistant turn's start."""
    lead = f"Instruction: {instruction}\n" if instruction else ""
    return f"{lead}{frontier_list_text(frontiers or ())}{question}<|im_end|>\n<|im_start|>assistant\n"


def prompt_prefix_ids(tokenizer: Any, instruction: str | None, system: str = DEFAULT_SYSTEM) -> list[int]:
    """Token ids of `prompt_prefix_text`."""
    return _encode(tokenizer, prompt_prefix_text(instruction, system))


def frame_segment_ids(tokenizer: Any, pose: Pose | str, tokens_per_frame: int) -> list[int]:
    """Token ids of one (pose, frame) segment; `pose` is an AgentState, (position, heading) or text."""
    return _encode(tokenizer, frame_segment_text(_pose_text(pose), tokens_per_frame))


def query_suffix_ids(tokenizer: Any, question: str = DEFAULT_QUESTION, instruction: str | None = None,
                     frontiers: Sequence[Sequence[float]] | None = None) -> list[int]:
    """Token ids of `query_suffix_text`."""
    return _encode(tokenizer, query_suffix_text(question, instruction, frontiers))


def answer_ids(tokenizer: Any, answer: str) -> list[int]:
    """Token ids of the answer followed by `<|im_end|>` (the model learns to stop)."""
    return _encode(tokenizer, f"{answer}<|im_end|>")


def kind_prefix_ids(tokenizer: Any) -> tuple[list[int], list[int]]:
    """The frontier answer and the target answer up to the first token where they differ (the kind word):
    what scores which kind the model means (`VLMAgentConfig.target_threshold`) and weighs it in the loss."""
    from navmem.policies.coordinates import AnswerKind, format_answer

    a, b = (answer_ids(tokenizer, format_answer(k, 0.0, 0.0)) for k in (AnswerKind.FRONTIER, AnswerKind.TARGET))
    i = next(i for i, (x, y) in enumerate(zip(a, b)) if x != y)
    return a[: i + 1], b[: i + 1]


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
    frontiers: Sequence[Sequence[float]] | None = None,
) -> NavPrompt:
    """AstraNav-Memory's sequence for `len(poses)` frames; with `answer`, training labels mask all else."""
    import torch

    ids = prompt_prefix_ids(tokenizer, instruction, system)
    for pose in poses:
        ids += frame_segment_ids(tokenizer, pose, tokens_per_frame)
    ids += query_suffix_ids(tokenizer, question, frontiers=frontiers)
    labels = None
    if answer is not None:
        ans = answer_ids(tokenizer, answer)
        labels = torch.tensor([IGNORE_INDEX] * len(ids) + ans, dtype=torch.long)
        ids += ans
    return NavPrompt(torch.tensor(ids, dtype=torch.long), labels, len(poses))
