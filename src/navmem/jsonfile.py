"""Reading a JSON file (gzip-compressed or plain) that may come from anywhere, within bounds.

`read_json(path, what)` refuses, with one NavmemError naming the file, what `json.loads` alone
would accept or crash on: a file larger than `MAX_FILE_BYTES`, a gzip stream that decompresses to
more than `MAX_JSON_BYTES` (stopped while decompressing, before the output is held), nesting deeper
than `MAX_JSON_DEPTH` (counted without recursion, so no RecursionError, whatever the interpreter's
recursion limit), NaN and infinities (not JSON), and integers of thousands of digits.
"""

from __future__ import annotations

import json
import re
import zlib
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError

MAX_FILE_BYTES = 1 << 30  # a file larger than this (as stored) is refused unread
MAX_JSON_BYTES = 1 << 30  # ... and so is one that decompresses to more (a gzip bomb stops here)
MAX_JSON_DEPTH = 64  # nesting of the whole document; episodes files need 5

_CHUNK = 1 << 24
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"')  # a JSON string literal, escapes included
_BRACKET = re.compile(r"[\[\]{}]")


def gunzip_bounded(raw: bytes, limit: int, path: str | Path) -> bytes:
    """Decompress every gzip member of `raw`, refusing output beyond `limit` bytes before holding it."""
    out: list[bytes] = []
    total = 0
    data = raw
    while data:
        d = zlib.decompressobj(wbits=31)
        while True:
            chunk = d.decompress(data, max(1, min(_CHUNK, limit + 1 - total)))
            total += len(chunk)
            out.append(chunk)
            if total > limit:
                raise NavmemError(f"{path}: decompresses to more than {limit} bytes; refusing to read it")
            data = d.unconsumed_tail
            if d.eof or not data:
                break
        if not d.eof:
            raise NavmemError(f"{path}: truncated or corrupt file (the gzip stream ends early)")
        data = d.unused_data.lstrip(b"\0")  # zero padding after a member is allowed, as gzip(1) does
    return b"".join(out)


def nesting_depth(text: str) -> int:
    """Deepest bracket nesting of a JSON text, ignoring brackets inside strings (no recursion)."""
    depth = deepest = 0
    for ch in _BRACKET.findall(_JSON_STRING.sub("", text)):
        depth += 1 if ch in "[{" else -1
        deepest = max(deepest, depth)
    return deepest


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number (strict JSON has no NaN or infinities)")


def parse_json_bytes(raw: bytes, path: str | Path, what: str = "JSON file") -> Any:
    """The JSON document of a file's bytes (gzip or plain), bounded in size and depth."""
    if len(raw) > MAX_FILE_BYTES:
        raise NavmemError(f"{path}: {len(raw)} bytes, more than the {MAX_FILE_BYTES} a {what} may hold")
    try:
        body = gunzip_bounded(raw, MAX_JSON_BYTES, path) if raw[:2] == b"\x1f\x8b" else raw
        if len(body) > MAX_JSON_BYTES:
            raise NavmemError(f"{path}: more than {MAX_JSON_BYTES} bytes of JSON; refusing to read it")
        text = body.decode("utf-8")
    except (EOFError, OSError, zlib.error, UnicodeDecodeError) as exc:
        raise NavmemError(f"{path}: truncated or corrupt {what} ({exc})") from None
    depth = nesting_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise NavmemError(f"{path}: JSON nested {depth} levels deep, more than {MAX_JSON_DEPTH}; not a {what}")
    try:
        return json.loads(text, parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as exc:  # invalid JSON, NaN/Infinity, an integer of 5000 digits
        raise NavmemError(f"{path}: not valid JSON ({exc})") from None


def read_json(path: str | Path, what: str = "JSON file") -> Any:
    """Read and parse `path` within the bounds above; NavmemError when missing or refused."""
    path = Path(path)
    if not path.is_file():
        raise NavmemError(f"{path}: {what} not found")
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise NavmemError(f"{path}: {size} bytes, more than the {MAX_FILE_BYTES} a {what} may hold")
        raw = path.read_bytes()
    except OSError as exc:
        raise NavmemError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    return parse_json_bytes(raw, path, what)
