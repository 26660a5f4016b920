"""The one typed settings parser: `--set key=value` text turned into dataclass field values.

Every command that takes settings (`navmem train --set`, `navmem eval --agent NAME --set`, the
options of `navmem generate`) reads them through this module, so a setting is written and refused
the same way everywhere:

- a key names a field of a dataclass config, or ``field.sub`` for a field of a nested dataclass
  config (one level: configs are at most two deep);
- the text is parsed by the field's type hint: ``bool`` (true/false, yes/no, on/off, 1/0), ``int``,
  ``float`` (finite), ``str``, an ``Enum`` or ``Literal`` (one of its values), a tuple of those
  (comma-separated), or any of them ``| None`` ("none");
- a field may carry a range in its metadata, ``field(default=1, metadata={"range": (1, None)})``
  (bounds inclusive, None: unbounded), checked as the value is parsed.

Bad input is a one-line `NavmemError` in one of these forms, prefixed with what the settings belong
to when the caller says (``agent 'frontier': ``):

    --set train.lrr=1: unknown key; did you mean train.lr? (valid keys: ...)
    --set train.steps=ten: expected an integer, got 'ten'
    --set lr: expected key=value, got 'lr'

Only the standard library and `navmem.errors` are imported: every floor may use this module.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from navmem.errors import NavmemError

_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")
_NONE = ("none", "null")
# Larger integers lose exactness in JSON readers and are never a sensible setting (a step count, a seed).
INT_LIMIT = 2**53


def unwrap_optional(hint: Any) -> tuple[Any, bool]:
    """(the type inside ``X | None``, True) for an optional hint, else (hint, False)."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return args[0], len(args) < len(typing.get_args(hint))
    return hint, False


def _choices(kind: Any) -> tuple[str, ...] | None:
    """The allowed texts of an Enum or Literal type, None for any other type."""
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        return tuple(str(m.value) for m in kind)
    if typing.get_origin(kind) is typing.Literal:
        return tuple(str(a) for a in typing.get_args(kind))
    return None


def _items(kind: Any) -> list[Any] | None:
    """The element types of a tuple/list hint ([int] for ``tuple[int, ...]``), None for a scalar."""
    if kind in (tuple, list):
        return [str]
    if typing.get_origin(kind) not in (tuple, list):
        return None
    args = typing.get_args(kind)
    return [args[0]] if len(args) == 2 and args[1] is Ellipsis else list(args) or [str]


def _scalar_words(kind: Any) -> str | None:
    choices = _choices(kind)
    if choices is not None:
        return "one of " + ", ".join(choices)
    return {bool: "a boolean (true or false)", int: "an integer", float: "a finite number",
            str: "a string"}.get(kind)


def _plural(kind: Any) -> str:
    return {bool: "booleans", int: "integers", float: "finite numbers", str: "strings"}.get(kind, "values")


def describe_type(hint: Any) -> str:
    """What a field of type `hint` takes, in words ("an integer or none", "2 comma-separated numbers")."""
    kind, optional = unwrap_optional(hint)
    items = _items(kind)
    if items is None:
        words = _scalar_words(kind) or f"a {getattr(kind, '__name__', kind)}"
    elif len(items) == 1:
        words = f"comma-separated {_plural(items[0])}"
    else:
        same = all(i is items[0] for i in items)
        words = f"{len(items)} comma-separated {_plural(items[0]) if same else 'values'}"
    return f"{words} or none" if optional else words


def is_settable(hint: Any) -> bool:
    """Whether a field of type `hint` can be set from text."""
    kind, _ = unwrap_optional(hint)
    items = _items(kind)
    return all(_scalar_words(k) is not None for k in (items if items is not None else [kind]))


class BadValue(ValueError):
    """A text that is not a value of its field's type; `expected` says what would be, in words."""

    def __init__(self, text: str, expected: str) -> None:
        super().__init__(f"expected {expected}, got {text!r}")
        self.text = text
        self.expected = expected


def _in_range(value: Any, bounds: tuple[Any, Any] | None) -> bool:
    if bounds is None or isinstance(value, (str, bool)) or value is None:
        return True
    low, high = bounds
    return (low is None or value >= low) and (high is None or value <= high)


def _range_words(bounds: tuple[Any, Any]) -> str:
    low, high = bounds
    if low is not None and high is not None:
        return f"in [{low}, {high}]"
    return f">= {low}" if low is not None else f"<= {high}"


def _parse_scalar(kind: Any, text: str) -> Any:
    """The value of `text` as `kind`; ValueError when it is not one."""
    choices = _choices(kind)
    if choices is not None:
        if text.strip() not in choices:
            raise ValueError(text)
        if isinstance(kind, type) and issubclass(kind, enum.Enum):
            return kind(next(m.value for m in kind if str(m.value) == text.strip()))
        return next(a for a in typing.get_args(kind) if str(a) == text.strip())
    if kind is bool:
        low = text.strip().lower()
        if low not in _TRUE + _FALSE:
            raise ValueError(text)
        return low in _TRUE
    if kind is int:
        value = int(text)  # "1.5", "1e3" and "nan" are refused: a count is written as one
        if abs(value) > INT_LIMIT:
            raise ValueError(text)
        return value
    if kind is float:
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(text)
        return value
    if kind is str:
        return text
    raise TypeError(kind)


def parse_text(hint: Any, text: str, bounds: tuple[Any, Any] | None = None) -> Any:
    """`text` as a value of the field type `hint`, within `bounds` (low, high; inclusive, None: open) for
    a number; `BadValue` ("expected an integer, got 'ten'") when it is not one."""
    kind, optional = unwrap_optional(hint)
    expected = describe_type(hint) + (f" {_range_words(bounds)}" if bounds is not None else "")
    if not is_settable(hint):
        raise TypeError(f"a setting of type {expected} cannot be set from text")
    if optional and text.strip().lower() in _NONE:
        return None
    items = _items(kind)
    try:
        if items is None:
            value = _parse_scalar(kind, text)
            values = [value]
        else:
            parts = [p.strip() for p in text.split(",") if p.strip()]  # "a,,b" and "a,b," are "a,b"
            if len(items) > 1 and len(parts) != len(items):
                raise ValueError(text)
            values = [_parse_scalar(items[min(i, len(items) - 1)], p) for i, p in enumerate(parts)]
            value = tuple(values) if (kind is tuple or typing.get_origin(kind) is tuple) else values
    except ValueError:
        raise BadValue(text, expected) from None
    if not all(_in_range(v, bounds) for v in values):
        raise BadValue(text, expected)
    return value


def parse_value(hint: Any, text: str, key: str, where: str = "",
                bounds: tuple[Any, Any] | None = None) -> Any:  # fmt: skip
    """`parse_text` for the setting `key`, a NavmemError naming it when `text` does not parse; `where`
    (e.g. "agent 'frontier': ") prefixes the message."""
    if not isinstance(text, str):
        raise NavmemError(f"{where}--set {key}={text!r}: expected text, got a {type(text).__name__}")
    try:
        return parse_text(hint, text, bounds)
    except BadValue as exc:
        raise NavmemError(f"{where}--set {key}={text}: {exc}") from None
    except TypeError as exc:
        raise NavmemError(f"{where}--set {key}: {exc}") from None


def _bounds(f: dataclasses.Field) -> tuple[Any, Any] | None:
    bounds = f.metadata.get("range")
    return tuple(bounds) if bounds is not None else None  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class Setting:
    """One settable field: its dotted key, type hint, range (from the field's metadata) and help."""

    key: str
    hint: Any
    bounds: tuple[Any, Any] | None = None
    help: str = ""


def settings_of(config_class: type, skip: Iterable[str] = ()) -> dict[str, Setting]:
    """key -> `Setting` for every settable field of a dataclass config: ``field``, and ``field.sub`` for
    the fields of a nested dataclass field (one level down). Fields named in `skip`, fields that are
    not init arguments and fields whose type cannot be read from text are left out."""
    skip = set(skip)
    out: dict[str, Setting] = {}
    hints = typing.get_type_hints(config_class)
    for f in dataclasses.fields(config_class):
        if not f.init or f.name in skip:
            continue
        hint = hints[f.name]
        inner, _ = unwrap_optional(hint)
        if dataclasses.is_dataclass(inner):
            sub_hints = typing.get_type_hints(inner)
            for sub in dataclasses.fields(inner):
                if sub.init and is_settable(sub_hints[sub.name]):
                    out[f"{f.name}.{sub.name}"] = Setting(f"{f.name}.{sub.name}", sub_hints[sub.name], _bounds(sub),
                                                          sub.metadata.get("help", ""))
        elif is_settable(hint):
            out[f.name] = Setting(f.name, hint, _bounds(f), f.metadata.get("help", ""))
    return out


def split_assignment(item: str) -> tuple[str, str]:
    """'key=value' -> (key, value): the key stripped, the value as given (it may hold '=' itself);
    `BadValue` ("expected key=value, got 'lr'") without an '=' or a key."""
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise BadValue(item, "key=value")
    return key.strip(), value


def parse_assignments(items: Iterable[str]) -> dict[str, str]:
    """["train.lr=0.01", ...] -> {"train.lr": "0.01"}; NavmemError for an item without '=' (a later
    assignment of the same key wins)."""
    out: dict[str, str] = {}
    for item in items:
        try:
            key, value = split_assignment(item)
        except BadValue as exc:
            raise NavmemError(f"--set {item}: {exc}") from None
        out[key] = value
    return out


def check_keys(assignments: Mapping[str, str], known: Iterable[str], where: str = "") -> None:
    """NavmemError for the first key (in sorted order) not in `known`, with its close matches and every valid key."""
    known = sorted(known)
    for key in sorted(assignments):
        if key in known:
            continue
        close = difflib.get_close_matches(key, known, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise NavmemError(f"{where}--set {key}={assignments[key]}: unknown key{hint} "
                          f"(valid keys: {', '.join(known) or 'none'})")


def parse_settings(settings: Mapping[str, Setting | Any], assignments: Mapping[str, str],
                   where: str = "", prefix: str = "") -> dict[str, Any]:  # fmt: skip
    """key -> typed value of every assignment; `settings` maps a key to its `Setting` or bare type hint.
    `prefix` is put before each key in messages (``train.`` when the keys are one section's)."""
    check_keys({prefix + k: v for k, v in assignments.items()}, [prefix + k for k in settings], where)
    out = {}
    for key, text in sorted(assignments.items()):
        setting = settings[key]
        if not isinstance(setting, Setting):
            setting = Setting(key, setting)
        out[key] = parse_value(setting.hint, text, prefix + key, where, setting.bounds)
    return out


def replace_fields(config: Any, values: Mapping[str, Any], where: str = "") -> Any:
    """`config` with typed `values` (keys ``field`` or ``field.sub``) in place; the config's own checks
    (its ``__post_init__``) run on the result, a TypeError or ValueError from them becomes a NavmemError."""
    top = {k: v for k, v in values.items() if "." not in k}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in values.items():
        if "." in key:
            parent, sub = key.split(".", 1)
            nested.setdefault(parent, {})[sub] = value
    hints = typing.get_type_hints(type(config)) if nested else {}
    try:
        for parent, subs in nested.items():
            current = getattr(config, parent)
            # an optional nested config left at None is built from its defaults and the values given
            top[parent] = (unwrap_optional(hints[parent])[0](**subs) if current is None
                           else dataclasses.replace(current, **subs))
        return dataclasses.replace(config, **top) if top else config
    except (TypeError, ValueError) as exc:
        raise NavmemError(f"{where}--set: bad value for {type(config).__name__}: {exc}") from None


def apply_settings(config: Any, assignments: Mapping[str, str], where: str = "", prefix: str = "",
                   skip: Iterable[str] = ()) -> Any:  # fmt: skip
    """A copy of dataclass `config` with every ``key=text`` of `assignments` parsed and applied (see the
    module doc); `config` itself is not changed."""
    values = parse_settings(settings_of(type(config), skip), assignments, where, prefix)
    return replace_fields(config, values, where)
