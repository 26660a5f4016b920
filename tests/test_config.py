"""The one settings parser (`navmem.config`): every type it reads, every error it gives, in the same words."""

from __future__ import annotations

import argparse
import enum
from dataclasses import dataclass, field
from typing import Literal, Optional

import pytest

from navmem.config import (BadValue, apply_settings, check_keys, describe_type, parse_assignments, parse_settings,
                           parse_text, parse_value, settings_of, split_assignment)
from navmem.errors import NavmemError


class Colour(str, enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Inner:
    width: int = 4
    scale: float = 1.0


@dataclass(frozen=True)
class Outer:
    steps: int = field(default=10, metadata={"range": (1, None), "help": "optimiser steps"})
    ratio: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    name: str = "a"
    fast: bool = False
    size: tuple[int, int] = (2, 3)
    tags: tuple[str, ...] = ()
    limit: int | None = None
    maybe: Optional[float] = 1.5  # noqa: UP045 - the typing spelling must read as well
    colour: Colour = Colour.RED
    mode: Literal["x", "y"] = "x"
    inner: Inner = Inner()
    nothing: Inner | None = None
    blob: dict = field(default_factory=dict)  # not settable from text: left out


def _error(call, *args, **kwargs) -> str:
    with pytest.raises(NavmemError) as err:
        call(*args, **kwargs)
    message = str(err.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("text, value", [
    ("true", True), ("Yes", True), ("on", True), ("1", True), ("false", False), ("no", False), ("OFF", False),
    ("0", False),
])
def test_booleans(text, value):
    assert parse_text(bool, text) is value


def test_each_type_parses():
    assert parse_text(int, "-7") == -7
    assert parse_text(float, "3e-4") == 3e-4
    assert parse_text(str, " a b ") == " a b "  # text is taken as given
    assert parse_text(tuple[int, int], "5, 6") == (5, 6)
    assert parse_text(tuple[str, ...], "a,,b,") == ("a", "b") and parse_text(tuple[str, ...], "") == ()
    assert parse_text(list[float], "1,2.5") == [1.0, 2.5]
    assert parse_text(int | None, "none") is None and parse_text(int | None, "3") == 3
    assert parse_text(Optional[float], "NULL") is None  # noqa: UP045
    assert parse_text(Colour, "blue") is Colour.BLUE
    assert parse_text(Literal["x", "y"], "y") == "y"


@pytest.mark.parametrize("hint, text, expected", [
    (int, "ten", "an integer"),
    (int, "1.5", "an integer"),
    (int, "1e3", "an integer"),
    (int, str(2**60), "an integer"),  # beyond JSON's exact integers
    (float, "abc", "a finite number"),
    (float, "nan", "a finite number"),
    (float, "inf", "a finite number"),
    (bool, "maybe", "a boolean (true or false)"),
    (tuple[int, int], "1", "2 comma-separated integers"),
    (tuple[int, ...], "1,x", "comma-separated integers"),
    (int | None, "nothing", "an integer or none"),
    (Colour, "green", "one of red, blue"),
    (Literal["x", "y"], "z", "one of x, y"),
])
def test_a_bad_value_says_what_was_expected_and_what_came(hint, text, expected):
    with pytest.raises(BadValue) as err:
        parse_text(hint, text)
    assert str(err.value) == f"expected {expected}, got {text!r}"
    assert describe_type(hint) == expected


def test_parse_value_names_the_key_and_where():
    assert _error(parse_value, int, "ten", "train.steps") == "--set train.steps=ten: expected an integer, got 'ten'"
    assert (_error(parse_value, float, "x", "p_stop", "agent 'random': ")
            == "agent 'random': --set p_stop=x: expected a finite number, got 'x'")
    assert "expected text" in _error(parse_value, int, 3, "steps")
    assert "cannot be set from text" in _error(parse_value, dict, "{}", "blob")


def test_ranges_from_field_metadata():
    assert _error(apply_settings, Outer(), {"steps": "0"}) == "--set steps=0: expected an integer >= 1, got '0'"
    assert _error(apply_settings, Outer(), {"ratio": "1.5"}) == "--set ratio=1.5: expected a finite number in [0.0, 1.0], got '1.5'"
    assert apply_settings(Outer(), {"steps": "1", "ratio": "1"}) == Outer(steps=1, ratio=1.0)


def test_settings_of_lists_fields_and_one_nested_level():
    keys = settings_of(Outer)
    assert list(keys) == ["steps", "ratio", "name", "fast", "size", "tags", "limit", "maybe", "colour", "mode",
                          "inner.width", "inner.scale", "nothing.width", "nothing.scale"]
    assert keys["steps"].bounds == (1, None) and keys["steps"].help == "optimiser steps"
    assert "steps" not in settings_of(Outer, skip=("steps",))


def test_apply_settings_types_every_field_and_leaves_the_config_alone():
    config = Outer()
    new = apply_settings(config, {"steps": "3", "fast": "yes", "size": "7,8", "tags": "a,b", "limit": "none",
                                  "maybe": "2", "colour": "blue", "mode": "y", "inner.width": "9",
                                  "nothing.scale": "0.5"})
    assert new == Outer(steps=3, fast=True, size=(7, 8), tags=("a", "b"), limit=None, maybe=2.0, colour=Colour.BLUE,
                        mode="y", inner=Inner(width=9), nothing=Inner(scale=0.5))
    assert config == Outer()


def test_unknown_keys_name_close_matches_and_every_valid_key():
    message = _error(apply_settings, Outer(), {"stepz": "3"})
    assert message.startswith("--set stepz=3: unknown key; did you mean steps? (valid keys: colour, fast, ")
    assert message.endswith("tags)")
    assert _error(check_keys, {"x": "1"}, [], "agent 'oracle': ") == "agent 'oracle': --set x=1: unknown key (valid keys: none)"
    # a section's prefix goes before each key, the valid ones included
    message = _error(apply_settings, Outer(), {"stepz": "1"}, prefix="train.")
    assert message.startswith("--set train.stepz=1: unknown key; did you mean train.steps")
    assert "(valid keys: train.colour, train.fast, train.inner.scale, " in message


def test_parse_settings_takes_bare_type_hints():
    assert parse_settings({"p_stop": float}, {"p_stop": "0.25"}) == {"p_stop": 0.25}


def test_assignments():
    assert parse_assignments(["a=1", " b = x=y", "a=2"]) == {"a": "2", "b": " x=y"}
    assert _error(parse_assignments, ["lr"]) == "--set lr: expected key=value, got 'lr'"
    assert split_assignment(" k =a=b") == ("k", "a=b")
    with pytest.raises(BadValue, match="^expected key=value, got '=1'$"):
        split_assignment("=1")
    assert "expected key=value" in _error(parse_assignments, ["=1"])


def test_the_config_own_checks_become_one_line_errors():
    @dataclass(frozen=True)
    class Checked:
        n: int = 1

        def __post_init__(self) -> None:
            if self.n > 5:
                raise ValueError(f"n must be <= 5, got {self.n}")

    assert _error(apply_settings, Checked(), {"n": "6"}) == "--set: bad value for Checked: n must be <= 5, got 6"


def test_the_same_words_on_every_path():
    """train --set, an agent's --set and a generate flag refuse a non-integer in the same words."""
    from navmem.agents.factory import check_spec
    from navmem.agents.base import AgentSpec
    from navmem.cli.generate import config_options
    from navmem.train.config import apply_overrides
    from navmem.train.recipes.toy_cpu import RECIPE

    tail = "expected an integer, got 'ten'"
    assert _error(apply_overrides, RECIPE.sections(), {"train.steps": "ten"}) == f"--set train.steps=ten: {tail}"
    assert _error(check_spec, AgentSpec("frontier", None, {"stuck_window": "ten"})) == (
        f"agent 'frontier': --set stuck_window=ten: {tail}")
    assert _error(check_spec, AgentSpec("astra", None, {"decide_every": "ten"})) == (
        f"agent 'astra': --set decide_every=ten: {tail}")

    @dataclass(frozen=True)
    class Pipeline:
        episodes: int = 2

    (option,) = config_options(Pipeline)
    with pytest.raises(argparse.ArgumentTypeError, match=f"^{tail}$"):
        option.parse("ten")
