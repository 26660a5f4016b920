"""The `--out` directory of every verb: checked before any work, swept of temporary files on failure.

`check_out_dir` refuses, with one line naming the path, what would fail only after minutes of work
or leave a traceback: a name too long for the file system, a path under a kernel file system
(/proc, /sys, /dev), an existing file where a directory is wanted, a parent that is a file, and a
directory that cannot be written (a read-only mount, or no write permission). Nothing is created.

`TempSweep` remembers the temporary files already under `--out` when a verb starts; when the verb
fails (disk full, Ctrl-C, bad input found late), it removes the temporary files and directories
that appeared since, so a failed run leaves only complete files behind (writers write a temporary
name, then rename; a name with ".tmp" in it is a file that was never finished).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

from navmem.errors import NavmemError

KERNEL_FILESYSTEMS = ("/proc", "/sys", "/dev")
TEMP_MARK = ".tmp"
_SWEEP_LIMIT = 200_000  # entries walked at most (a dataset directory can be large; stop rather than stall)


def _limits(existing: str) -> tuple[int, int]:
    """(NAME_MAX, PATH_MAX) of the file system holding `existing` (POSIX defaults when unknown)."""
    try:
        return os.pathconf(existing, "PC_NAME_MAX"), os.pathconf(existing, "PC_PATH_MAX")
    except (OSError, ValueError):
        return 255, 4096


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _read_only_mount(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def check_out_dir(out: str) -> None:
    """NavmemError (one line, naming `out`) when `out` cannot become a writable directory."""
    if not out or "\0" in out:
        raise NavmemError(f"--out {out!r}: expected a directory path")
    path = Path(os.path.abspath(out))
    anchor = _nearest_existing(path)
    name_max, path_max = _limits(str(anchor))
    long_parts = [part for part in path.parts if len(os.fsencode(part)) > name_max]
    if long_parts:
        raise NavmemError(
            f"--out {out[:60]}...: name too long ({len(os.fsencode(long_parts[0]))} bytes in one part, "
            f"the limit is {name_max})"
        )
    if len(os.fsencode(str(path))) >= path_max:
        raise NavmemError(f"--out {out[:60]}...: path too long ({len(os.fsencode(str(path)))} bytes, limit {path_max})")
    real = os.path.realpath(path)
    for root in KERNEL_FILESYSTEMS:
        if real == root or real.startswith(root + "/"):
            raise NavmemError(f"--out {out}: lies under {root}, a kernel file system; choose a directory on disk")
    if path.exists() and not path.is_dir():
        raise NavmemError(f"--out {out}: exists and is not a directory")
    if not anchor.is_dir():
        raise NavmemError(f"--out {out}: {anchor} is a file, not a directory")
    if _read_only_mount(anchor):
        raise NavmemError(f"--out {out}: {anchor} is on a read-only file system")
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise NavmemError(f"--out {out}: {anchor} is not writable (permission denied)")


def _temp_entries(root: Path) -> set[str]:
    """Paths under `root` whose name marks an unfinished write (directories not descended into)."""
    found: set[str] = set()
    if not root.is_dir():
        return found
    seen = 0
    for dirpath, dirnames, filenames in os.walk(root):
        seen += len(dirnames) + len(filenames)
        for name in filenames:
            if TEMP_MARK in name:
                found.add(os.path.join(dirpath, name))
        for name in list(dirnames):
            if TEMP_MARK in name:
                found.add(os.path.join(dirpath, name))
                dirnames.remove(name)
        if seen > _SWEEP_LIMIT:
            break
    return found


class TempSweep:
    """Temporary files under an output directory: those present at start are left alone."""

    def __init__(self, out: str) -> None:
        """Remember the temporary entries under `out` now."""
        self.root = Path(out)
        self.before = _temp_entries(self.root)

    def remove_new(self) -> list[str]:
        """Remove the temporary entries that appeared since the start; returns their paths."""
        removed = sorted(_temp_entries(self.root) - self.before)
        for entry in removed:
            with contextlib.suppress(OSError):
                if os.path.isdir(entry) and not os.path.islink(entry):
                    shutil.rmtree(entry)
                else:
                    os.unlink(entry)
        return removed
