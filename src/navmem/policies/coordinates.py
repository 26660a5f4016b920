"""Coordinate answers and the 2-D map convention, shared by the data pipelines and every policy.

A navigator answers with `<coordinate>x, y</coordinate>` naming the next frontier or the target, e.g.
"The next frontier is at <coordinate>1.25, -3.50</coordinate>." The data pipelines write such answers
(`format_answer`) into their samples, and agents read them back (`parse_coordinate`), whatever model
produced them, so the format lives here, outside any policy family.

2-D map convention (poses in prompts and `<coordinate>` answers): metres in the **world xz plane**,
**x = world x, y = world z** (Habitat's world frame: y up, heading 0 looks along −z, so "ahead" at
heading 0 is decreasing map y). `world_to_map` / `map_to_world` convert.

`parse_coordinate` never raises: it returns a `ParsedCoordinate` or a `ParseFailure` with a typed reason.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from navmem.errors import NavmemError

OPEN_TAG, CLOSE_TAG = "<coordinate>", "</coordinate>"
DEFAULT_MAX_ABS = 1000.0  # metres; anything farther is garbage, not a house


class AnswerKind(str, Enum):
    """What a coordinate answer names."""

    FRONTIER = "frontier"
    TARGET = "target"


def world_to_map(position: Sequence[float]) -> tuple[float, float]:
    """World (x, y, z) → map (x, y) = (world x, world z)."""
    return float(position[0]), float(position[2])


def map_to_world(x: float, y: float, height: float = 0.0) -> tuple[float, float, float]:
    """Map (x, y) → world (x, height, y)."""
    return float(x), float(height), float(y)


def format_coordinate(x: float, y: float) -> str:
    """'<coordinate>x, y</coordinate>' with two decimals (centimetres)."""
    return f"{OPEN_TAG}{format_number(x)}, {format_number(y)}{CLOSE_TAG}"


def format_answer(kind: AnswerKind | str, x: float, y: float) -> str:
    """The training answer: 'The next frontier is at <coordinate>…</coordinate>.' or '…target…'."""
    try:
        kind = AnswerKind(kind)
    except ValueError:
        raise NavmemError(f"answer kind {kind!r} must be 'frontier' or 'target'") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise NavmemError(f"answer coordinate ({x}, {y}) must be finite")
    subject = "The next frontier" if kind is AnswerKind.FRONTIER else "The target"
    return f"{subject} is at {format_coordinate(x, y)}."


def format_number(v: float) -> str:
    """Metres with two decimals (centimetres), never '-0.00'."""
    s = f"{v:.2f}"
    return "0.00" if s == "-0.00" else s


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
    """A parsed answer: map (x, y) in metres and what it names (None when the text does not say)."""

    x: float
    y: float
    kind: AnswerKind | None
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
    kind = AnswerKind.TARGET if "target" in before else AnswerKind.FRONTIER if "frontier" in before else None
    return ParsedCoordinate(values[0], values[1], kind, text)
