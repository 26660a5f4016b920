"""Prompt building (segment-wise = whole), the map convention, labels, and the answer parser."""

from __future__ import annotations

import math

import pytest
import torch

from navmem.errors import NavmemError
from navmem.policies.astra.prompt import (
    IGNORE_INDEX,
    build_navigation_prompt,
    format_pose,
    frame_segment_text,
    prompt_prefix_text,
    query_suffix_text,
)
from navmem.policies.coordinates import (
    FailureReason,
    ParsedCoordinate,
    ParseFailure,
    format_answer,
    format_coordinate,
    map_to_world,
    parse_coordinate,
    world_to_map,
)
from navmem.policies.astra.tiny import COORDINATE_TOKENS, QWEN_SPECIAL_TOKENS
from navmem.sim.base import AgentState

POSES = [AgentState((1.0, 0.0, -2.0), math.pi / 2), ((3.25, 0.0, 4.5), -0.1), "pose x=0.00 y=0.00 heading=0"]


def test_tokenizer_has_qwen_specials(tok):
    for token in (*QWEN_SPECIAL_TOKENS, *COORDINATE_TOKENS):
        ids = tok(token, add_special_tokens=False)["input_ids"]
        assert len(ids) == 1 and tok.convert_ids_to_tokens(ids)[0] == token


def test_segments_tokenise_like_the_whole_string(tok):
    prompt = build_navigation_prompt(tok, "Go to the bed.", POSES, 5, answer=format_answer("target", 1, 2))
    text = prompt_prefix_text("Go to the bed.")
    text += "".join(frame_segment_text(p if isinstance(p, str) else _pose(p), 5) for p in POSES)
    text += query_suffix_text() + format_answer("target", 1, 2) + "<|im_end|>"
    whole = tok(text, add_special_tokens=False)["input_ids"]
    assert prompt.input_ids.tolist() == whole
    assert tok.decode(prompt.input_ids) == text
    assert int((prompt.input_ids == tok.convert_tokens_to_ids("<|image_pad|>")).sum()) == 15
    assert prompt.num_frames == 3


def _pose(p):
    return format_pose(p.position, p.heading) if isinstance(p, AgentState) else format_pose(*p)


def test_labels_mask_everything_but_the_answer(tok):
    answer = format_answer("frontier", -0.5, 2.25)
    prompt = build_navigation_prompt(tok, "find a plant", POSES[:2], 4, answer=answer)
    keep = prompt.labels != IGNORE_INDEX
    assert torch.equal(prompt.labels[keep], prompt.input_ids[keep])
    n = int(keep.sum())
    assert keep[-n:].all() and not keep[:-n].any()
    assert tok.decode(prompt.input_ids[keep]) == answer + "<|im_end|>"
    assert build_navigation_prompt(tok, "find a plant", POSES[:2], 4).labels is None


def test_map_convention_and_pose_text():
    assert world_to_map((1.5, 0.0, -2.0)) == (1.5, -2.0)
    assert map_to_world(1.5, -2.0) == (1.5, 0.0, -2.0)
    assert format_pose((1.5, 0.0, -2.0), math.pi / 2) == "pose x=1.50 y=-2.00 heading=90"
    assert format_pose((0.0, 0.0, -0.001), -math.pi / 2) == "pose x=0.00 y=0.00 heading=270"
    with pytest.raises(NavmemError):
        format_answer("door", 0, 0)


@pytest.mark.parametrize("x,y", [(0.0, 0.0), (1.25, -3.5), (-12.34, 56.78), (0.004, -0.004)])
def test_format_then_parse_round_trip(x, y):
    for kind in ("frontier", "target"):
        parsed = parse_coordinate(format_answer(kind, x, y))
        assert isinstance(parsed, ParsedCoordinate) and parsed.ok
        assert parsed.kind == kind
        assert parsed.x == pytest.approx(round(x, 2) + 0.0, abs=1e-9) and parsed.y == pytest.approx(round(y, 2), abs=1e-9)


@pytest.mark.parametrize(
    "text,x,y",
    [
        ("<coordinate>1, 2</coordinate>", 1.0, 2.0),
        ("go <coordinate> -1.5 ,+2e1 </coordinate> now", -1.5, 20.0),
        ("<coordinate>(3.0, 4.0)</coordinate>", 3.0, 4.0),
        ("<coordinate>[.5, 6.]</coordinate>", 0.5, 6.0),
    ],
)
def test_lenient_but_valid_answers(text, x, y):
    parsed = parse_coordinate(text)
    assert isinstance(parsed, ParsedCoordinate) and (parsed.x, parsed.y) == (x, y) and parsed.kind is None


MALFORMED = [
    ("", FailureReason.NO_TAG),
    ("The target is at 1.0, 2.0.", FailureReason.NO_TAG),
    ("<coordinate>1.0, 2.0", FailureReason.UNBALANCED_TAGS),
    ("1.0, 2.0</coordinate>", FailureReason.UNBALANCED_TAGS),
    ("</coordinate>1.0, 2.0<coordinate>", FailureReason.UNBALANCED_TAGS),
    ("<coordinate><coordinate>1, 2</coordinate>", FailureReason.UNBALANCED_TAGS),
    ("<coordinate>1, 2</coordinate> or <coordinate>3, 4</coordinate>", FailureReason.MULTIPLE_TAGS),
    ("<coordinate>1, 2</coordinate><coordinate>1, 2</coordinate>", FailureReason.MULTIPLE_TAGS),
    ("<coordinate></coordinate>", FailureReason.WRONG_ARITY),
    ("<coordinate>1.0</coordinate>", FailureReason.WRONG_ARITY),
    ("<coordinate>1.0, 2.0, 3.0</coordinate>", FailureReason.WRONG_ARITY),
    ("<coordinate>1.0 2.0</coordinate>", FailureReason.WRONG_ARITY),
    ("<coordinate>one, two</coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>1.0, </coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>nan, 1</coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>inf, 1</coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>1..2, 3</coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>1.2.3, 4</coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>0x10, 4</coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>1 m, 2 m</coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>--1, 2</coordinate>", FailureReason.BAD_NUMBER),
    ("<coordinate>1e999, 2</coordinate>", FailureReason.OUT_OF_RANGE),
    ("<coordinate>12345, 2</coordinate>", FailureReason.OUT_OF_RANGE),
    ("<coordinate>1, -1e4</coordinate>", FailureReason.OUT_OF_RANGE),
    (None, FailureReason.NOT_TEXT),
    (42, FailureReason.NOT_TEXT),
    (b"<coordinate>1, 2</coordinate>", FailureReason.NOT_TEXT),
]


@pytest.mark.parametrize("text,reason", MALFORMED, ids=[f"{i}-{r.name.lower()}" for i, (_, r) in enumerate(MALFORMED)])
def test_malformed_answers_fail_with_a_typed_reason(text, reason):
    result = parse_coordinate(text)
    assert isinstance(result, ParseFailure) and not result.ok
    assert result.reason is reason, result.message
    assert result.message


def test_range_is_configurable():
    assert isinstance(parse_coordinate(format_coordinate(30.0, 1.0), max_abs=20.0), ParseFailure)
    assert isinstance(parse_coordinate(format_coordinate(19.0, 1.0), max_abs=20.0), ParsedCoordinate)


def test_bad_pose_and_token_count_are_errors(tok):
    with pytest.raises(NavmemError, match="pose"):
        build_navigation_prompt(tok, "x", [object()], 4)
    with pytest.raises(NavmemError, match="tokens_per_frame"):
        build_navigation_prompt(tok, "x", POSES[:1], 0)
