"""The only place that writes files: atomic writes, strict JSON, the file lock and PNG encoding.

Every artifact navmem writes goes through `atomic_target` (or the `atomic_write_*` helpers built
on it): the bytes go to a unique temporary name in the target's own directory (same filesystem,
so the rename is atomic; unique, so two writers never share a temporary file), the file is
fsynced, renamed over the target, and the directory is fsynced so the rename itself survives a
power cut. Readers therefore see the old file or the new one, never half of one. Whole
directories (checkpoints) get the same guarantee from `atomic_directory`: filled under a unique
temporary name beside the target, fsynced, then renamed into place; `atomic_symlink` swaps a
link (a run's `latest`) in one rename. A failure (disk full, read-only mount, a name too long)
removes the temporary file and re-raises the
OSError with the target as its filename (its errno kept, for the CLI's one-line "disk full at
PATH" report), so nothing half-written is left behind.

JSON is always strict: NaN and infinities have no JSON spelling, so `dumps_json` refuses them
with a message naming the key (`metrics.spl`, `rows[3].x`) instead of writing `NaN`.

`file_lock` is an exclusive, non-blocking flock: the kernel drops it when its holder dies, so a
killed run never leaves a stale lock. `encode_png` / `decode_png` are the one lossless,
deterministic PNG codec (same pixels -> same bytes, on every run and machine).
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from navmem.errors import NavmemError

PNG_COMPRESS_LEVEL = 6  # zlib level: level 9 is ~2x slower for ~2% smaller frames


# ----------------------------------------------------------------------------- atomic writes
def fsync_dir(path: str | Path) -> None:
    """Make a rename or creation inside directory `path` durable (a no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems (e.g. certain network mounts) refuse fsync on directories
    finally:
        os.close(fd)


def _write_error(path: Path, exc: OSError) -> OSError:
    """The failure to re-raise: the same one, naming the target instead of its temporary file."""
    if exc.filename is None or exc.filename == str(path):
        return exc  # e.g. ENOSPC from write(): the CLI reports "disk full under OUT"
    return OSError(exc.errno, exc.strerror or type(exc).__name__, str(path))


@contextlib.contextmanager
def atomic_target(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on a clean exit it is fsynced and renamed onto `path`.

    For writers that want a file name (pyarrow, Pillow). On any exception the temporary file is
    removed and an OSError is re-raised naming `path`. The parent directory is created.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name[:100]}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise _write_error(path, exc) from None
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        error = _write_error(path, exc)
        if error is exc:
            raise
        raise error from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` atomically and durably (see the module docstring)."""
    with atomic_target(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 `text` to `path` atomically and durably."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_symlink(link: str | Path, points_to: str) -> None:
    """Make `link` a symlink to `points_to`, replacing what `link` was in one rename (never absent)."""
    link = Path(link)
    fd, name = tempfile.mkstemp(prefix=f".{link.name[:100]}.", suffix=".tmp", dir=link.parent)
    os.close(fd)
    os.unlink(name)  # only the unique name is wanted: symlink() refuses an existing path
    try:
        os.symlink(points_to, name)
        os.replace(name, link)
    except BaseException:
        Path(name).unlink(missing_ok=True)
        raise
    fsync_dir(link.parent)


# ----------------------------------------------------------------------------- atomic directories
def fsync_tree(directory: str | Path) -> None:
    """fsync every file and folder under `directory` (and it), so a rename of it publishes durable bytes."""
    directory = Path(directory)
    for path in sorted(directory.rglob("*")):
        if path.is_symlink():
            continue
        if path.is_dir():
            fsync_dir(path)
        else:
            with open(path, "rb+") as fh:
                os.fsync(fh.fileno())
    fsync_dir(directory)


def seal_directory(tmp: str | Path, target: str | Path, replace: bool = False) -> None:
    """Publish the finished directory `tmp` as `target` by rename (same parent), fsynced first.

    An existing `target` is refused (NavmemError) unless `replace`: then it is moved aside to a
    unique name, `tmp` renamed into place (the old one put back if that fails), and the old removed.
    """
    tmp, target = Path(tmp), Path(target)
    fsync_tree(tmp)
    old = None
    if target.exists() or target.is_symlink():
        if not replace:
            raise NavmemError(f"{target} already exists; refusing to replace it")
        old = Path(tempfile.mkdtemp(prefix=f".{target.name[:100]}.old-", dir=target.parent))
        os.rmdir(old)  # only the unique name is wanted
        os.replace(target, old)
    try:
        os.rename(tmp, target)
    except BaseException:
        if old is not None:
            os.replace(old, target)
        raise
    fsync_dir(target.parent)
    if old is not None:
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_directory(target: str | Path, replace: bool = False) -> Iterator[Path]:
    """Yield a fresh temporary directory beside `target`; on a clean exit it becomes `target`.

    Fill it inside the `with` block; on success every file is fsynced and the directory renamed
    into place (see `seal_directory`: an existing target is replaced only when `replace`), so a
    reader sees the whole directory or none of it. On any exception the temporary one is removed.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name[:100]}.tmp-", dir=target.parent))
    try:
        yield tmp
        seal_directory(tmp, target, replace=replace)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# ----------------------------------------------------------------------------- strict JSON
def _check_finite(value: Any, where: str) -> None:
    """Raise NavmemError at the first NaN or infinity in `value`, naming its key path."""
    if isinstance(value, float):
        if not math.isfinite(value):
            raise NavmemError(f"{where}: {value!r} is not a finite number and has no JSON form")
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_finite(v, f"{where}[{i}]")


def dumps_json(payload: Any, indent: int | None = 2, what: str = "json") -> str:
    """Strict JSON text of `payload` (sorted keys, newline-terminated when indented).

    NaN and infinities are refused with a NavmemError naming the key (`what` prefixes the path).
    """
    _check_finite(payload, what)
    try:
        text = json.dumps(payload, indent=indent, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise NavmemError(f"{what}: cannot be written as JSON ({exc})") from None
    return text + "\n" if indent is not None else text


def atomic_write_json(path: str | Path, payload: Any, indent: int | None = 2) -> None:
    """Write `payload` as strict JSON (sorted keys) to `path` atomically; NaN/inf refused by key."""
    path = Path(path)
    atomic_write_text(path, dumps_json(payload, indent=indent, what=path.name))


# ----------------------------------------------------------------------------- the lock
@contextlib.contextmanager
def file_lock(path: str | Path, busy_message: str) -> Iterator[None]:
    """Hold an exclusive lock on the file `path` (created if needed) for the `with` block.

    Non-blocking: when another process holds it, NavmemError(busy_message) is raised at once,
    since two writers of one run or dataset would duplicate or tear its files.
    """
    path = Path(path)
    try:
        fh = open(path, "a+")  # noqa: SIM115 - held for the whole block
    except OSError as exc:
        raise _write_error(path, exc) from None
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise NavmemError(busy_message) from None
        yield
    finally:
        fh.close()  # closing releases the flock


# ----------------------------------------------------------------------------- PNG
def encode_png(image: np.ndarray, compress_level: int = PNG_COMPRESS_LEVEL) -> bytes:
    """Lossless, deterministic PNG bytes of an (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA image.

    Floats in [0, 1] are scaled to 0-255; anything else is cast to uint8 (values must fit).
    """
    from PIL import Image

    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        if np.issubdtype(arr.dtype, np.floating):
            arr = np.clip(np.rint(arr * 255.0), 0, 255)
        arr = arr.astype(np.uint8)
    if arr.ndim == 3 and arr.shape[-1] == 1:
        arr = arr[..., 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[-1] not in (3, 4)) or arr.size == 0:
        raise NavmemError(f"cannot encode an image of shape {arr.shape} as PNG; expected (H, W[, 3 or 4])")
    buf = io.BytesIO()
    # uint8 (H, W), (H, W, 3), (H, W, 4) map to Pillow's L, RGB, RGBA without naming the mode.
    Image.fromarray(np.ascontiguousarray(arr)).save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def decode_png(data: bytes, where: str) -> np.ndarray:
    """An (H, W, 3) uint8 image from PNG bytes; NavmemError naming `where` if they do not decode."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGB"))
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{where}: frame does not decode as PNG ({exc})") from None


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write `image` as a PNG file atomically."""
    atomic_write_bytes(path, encode_png(image))
