"""navmem.files: atomic writes leave the old file or the new one, strict JSON, the lock, the PNG codec."""

from __future__ import annotations

import errno
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from navmem.errors import NavmemError
from navmem.files import (
    atomic_directory,
    atomic_symlink,
    atomic_target,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    decode_png,
    dumps_json,
    encode_png,
    file_lock,
)


def test_atomic_writes_replace_the_file_and_leave_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "a.txt"
    atomic_write_text(path, "one")
    atomic_write_text(path, "two ü")
    assert path.read_text(encoding="utf-8") == "two ü"
    atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.txt", "b.bin", "sub"]


def test_a_failing_writer_keeps_the_old_file_and_removes_its_temporary(tmp_path: Path) -> None:
    path = tmp_path / "data.parquet"
    path.write_text("old")
    with pytest.raises(ZeroDivisionError):
        with atomic_target(path) as tmp:
            tmp.write_text("half of the new")
            1 / 0
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["data.parquet"]


def test_temporaries_are_unique_per_write(tmp_path: Path) -> None:
    with atomic_target(tmp_path / "x") as a, atomic_target(tmp_path / "x") as b:
        assert a != b and a.parent == b.parent == tmp_path and a.name.startswith(".x.")
        a.write_text("a")
        b.write_text("b")
    assert (tmp_path / "x").read_text() in ("a", "b")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_an_unwritable_target_names_the_target(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(PermissionError) as info:
            atomic_write_json(ro / "f.json", {"a": 1})
        assert info.value.filename == str(ro / "f.json")
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize("where", ["/proc/navmem-test.json", "name-too-long"], ids=["proc", "long-name"])
def test_impossible_targets_raise_the_os_error_naming_the_target(tmp_path: Path, where: str) -> None:
    # The OSError (errno kept) reaches the CLI, which reports it in one line ("disk full at PATH").
    path = Path(where) if where.startswith("/") else tmp_path / ("n" * 300 + ".json")
    with pytest.raises(OSError) as info:
        atomic_write_json(path, {"a": 1})
    assert info.value.filename == str(path) and info.value.errno is not None
    if not where.startswith("/"):
        assert list(tmp_path.iterdir()) == []


def test_a_file_where_the_directory_should_be(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(OSError) as info:
        atomic_write_json(tmp_path / "f" / "out.json", {})
    assert info.value.filename == str(tmp_path / "f" / "out.json")


@pytest.mark.parametrize("payload, key", [
    ({"metrics": {"spl": float("nan")}}, r"m.json.metrics.spl: nan"),
    ({"rows": [{"x": 1.0}, {"x": float("inf")}]}, r"m.json.rows\[1\].x: inf"),
    ({"v": (1.0, -float("inf"))}, r"m.json.v\[1\]: -inf"),
], ids=["nested-nan", "list-inf", "tuple-minus-inf"])
def test_json_refuses_non_finite_numbers_by_key(tmp_path: Path, payload: dict, key: str) -> None:
    with pytest.raises(NavmemError, match=key):
        atomic_write_json(tmp_path / "m.json", payload)
    assert not (tmp_path / "m.json").exists()


def test_json_is_sorted_strict_and_round_trips(tmp_path: Path) -> None:
    payload = {"b": [1, 2.5, None, "s"], "a": {"z": True}}
    atomic_write_json(tmp_path / "p.json", payload)
    text = (tmp_path / "p.json").read_text()
    assert text == json.dumps(payload, indent=2, sort_keys=True) + "\n"
    assert json.loads(text) == payload
    with pytest.raises(NavmemError, match="cannot be written as JSON"):
        dumps_json({"x": object()})


def test_the_lock_refuses_a_second_holder_and_dies_with_its_process(tmp_path: Path) -> None:
    lock = tmp_path / ".lock"
    with file_lock(lock, "busy: another writer"):
        with pytest.raises(NavmemError, match="busy: another writer"):
            with file_lock(lock, "busy: another writer"):
                pass
        # Another process sees it held too.
        code = ("import sys; from navmem.files import file_lock\n"
                "try:\n    file_lock(sys.argv[1], 'held').__enter__()\nexcept Exception as e:\n    print(e)")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
        out = subprocess.run([sys.executable, "-c", code, str(lock)], capture_output=True, text=True, env=env,
                             timeout=60)
        assert out.stdout.strip() == "held"
    with file_lock(lock, "busy"):  # released on exit
        pass


@pytest.mark.parametrize("shape", [(5, 7), (5, 7, 3), (5, 7, 4), (5, 7, 1)], ids=["grey", "rgb", "rgba", "one-channel"])
def test_png_is_lossless_and_deterministic(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=shape, dtype=np.uint8)
    data = encode_png(image)
    assert data == encode_png(image.copy()) and data.startswith(b"\x89PNG")
    back = np.asarray(Image.open(io.BytesIO(data)))
    np.testing.assert_array_equal(back, image[..., 0] if shape[-1] == 1 else image)
    if len(shape) == 3 and shape[-1] == 3:
        np.testing.assert_array_equal(decode_png(data, "x"), image)


def test_png_scales_floats_and_refuses_other_shapes() -> None:
    grey = np.asarray(Image.open(io.BytesIO(encode_png(np.array([[0.0, 1.0]])))))
    assert grey.tolist() == [[0, 255]]
    with pytest.raises(NavmemError, match=r"shape \(2, 2, 2\)"):
        encode_png(np.zeros((2, 2, 2), np.uint8))
    with pytest.raises(NavmemError, match="where: frame does not decode"):
        decode_png(b"not a png", "where")


_FULL_DISK = """
import resource, signal, sys
from pathlib import Path
from navmem.files import atomic_write_bytes
root = Path(sys.argv[1])
(root / "f.bin").write_bytes(b"old")
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG, as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
try:
    atomic_write_bytes(root / "f.bin", b"x" * 100_000)
except OSError as exc:
    print(exc.errno, exc.filename)
"""


def test_a_full_disk_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", _FULL_DISK, str(tmp_path)], capture_output=True, text=True,
                         env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == str(errno.EFBIG)  # the OSError itself reaches the caller
    assert (tmp_path / "f.bin").read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


# ----------------------------------------------------------------------------- directories
def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_an_atomic_directory_appears_whole_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "nested" / "ckpt"
    with atomic_directory(target) as tmp:
        assert tmp.parent == target.parent and tmp.is_dir() and not target.exists()
        (tmp / "a.bin").write_bytes(b"a")
        atomic_write_text(tmp / "sub" / "b.txt", "b")
    assert _tree(target) == {"a.bin": b"a", "sub/b.txt": b"b"}
    assert [p.name for p in target.parent.iterdir()] == ["ckpt"]


def test_an_existing_directory_is_replaced_only_when_asked(tmp_path: Path) -> None:
    target = tmp_path / "ckpt"
    target.mkdir()
    (target / "old.bin").write_bytes(b"old")
    with pytest.raises(NavmemError, match="ckpt already exists"):
        with atomic_directory(target) as tmp:
            (tmp / "new.bin").write_bytes(b"new")
    assert _tree(target) == {"old.bin": b"old"} and [p.name for p in tmp_path.iterdir()] == ["ckpt"]
    with atomic_directory(target, replace=True) as tmp:
        (tmp / "new.bin").write_bytes(b"new")
    assert _tree(target) == {"new.bin": b"new"}  # replaced whole: nothing of the old one is kept
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]


def test_a_failing_directory_writer_keeps_the_old_one_and_removes_its_temporary(tmp_path: Path) -> None:
    target = tmp_path / "ckpt"
    target.mkdir()
    (target / "old.bin").write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_directory(target, replace=True) as tmp:
            (tmp / "half.bin").write_bytes(b"half")
            raise RuntimeError("boom")
    assert _tree(target) == {"old.bin": b"old"} and [p.name for p in tmp_path.iterdir()] == ["ckpt"]


def test_atomic_symlink_replaces_the_link_in_place(tmp_path: Path) -> None:
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    atomic_symlink(tmp_path / "latest", "one")
    atomic_symlink(tmp_path / "latest", "two")
    assert os.readlink(tmp_path / "latest") == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest", "one", "two"]
