"""The bounded JSON reader: gzip members and padding, size bounds before decompressing, depth, strict numbers."""

from __future__ import annotations

import gzip
import json

import pytest

from navmem import jsonfile
from navmem.errors import NavmemError
from navmem.jsonfile import nesting_depth, parse_json_bytes, read_json


def test_plain_gzip_multi_member_and_padding_agree(tmp_path):
    doc = {"episodes": [{"a": [1, 2.5, "x]"]}]}
    text = json.dumps(doc).encode()
    half = len(text) // 2
    forms = {
        "plain": text,
        "gzip": gzip.compress(text, mtime=0),
        "two-members": gzip.compress(text[:half], mtime=0) + gzip.compress(text[half:], mtime=0),
        "padded": gzip.compress(text, mtime=0) + b"\0" * 7,
    }
    for name, raw in forms.items():
        (tmp_path / name).write_bytes(raw)
        assert read_json(tmp_path / name) == doc, name


def test_decompressed_size_is_bounded_while_decompressing(monkeypatch):
    monkeypatch.setattr(jsonfile, "MAX_JSON_BYTES", 10_000)
    bomb = gzip.compress(b" " * 5_000_000, mtime=0)  # 5 MB of spaces in ~5 kB
    seen = []
    real = jsonfile.zlib.decompressobj

    class Spy:
        def __init__(self, **kw):
            self.d = real(**kw)

        def decompress(self, data, max_length=0):
            out = self.d.decompress(data, max_length)
            seen.append(len(out))
            return out

        def __getattr__(self, name):
            return getattr(self.d, name)

    monkeypatch.setattr(jsonfile.zlib, "decompressobj", Spy)
    with pytest.raises(NavmemError, match="decompresses to more than 10000 bytes"):
        parse_json_bytes(bomb, "bomb.json.gz")
    assert sum(seen) <= 10_001  # never more than the bound (plus the byte that proves it) was inflated


def test_stored_size_is_bounded(monkeypatch, tmp_path):
    monkeypatch.setattr(jsonfile, "MAX_FILE_BYTES", 100)
    (tmp_path / "big.json").write_text(json.dumps({"x": "y" * 200}))
    with pytest.raises(NavmemError, match=r"big.json: \d+ bytes, more than the 100"):
        read_json(tmp_path / "big.json")


@pytest.mark.parametrize(
    "text, depth",
    [('{"a": "[[[["}', 1), ('{"a": "\\\\"}', 1), ('[[1], {"b": [2]}]', 3), ('"\\"[{"', 0)],
    ids=["brackets-in-string", "escaped-backslash", "nested", "escaped-quote"],
)
def test_nesting_depth_ignores_strings(text, depth):
    json.loads(text)
    assert nesting_depth(text) == depth


@pytest.mark.parametrize(
    "raw, message",
    [
        (b"[" * 70 + b"]" * 70, "nested 70 levels deep"),
        (b'{"x": NaN}', "NaN is not a JSON number"),
        (b'{"x": -Infinity}', "-Infinity is not a JSON number"),
        (b'{"x": ' + b"7" * 5000 + b"}", "not valid JSON"),
        (gzip.compress(b'{"x": 1}', mtime=0)[:-5], "truncated or corrupt"),
        (b"\xff\xfe{}", "truncated or corrupt"),
    ],
    ids=["deep", "nan", "minus-infinity", "5000-digit-integer", "truncated-gzip", "not-utf8"],
)
def test_refusals(raw, message):
    with pytest.raises(NavmemError, match=message):
        parse_json_bytes(raw, "f.json")
