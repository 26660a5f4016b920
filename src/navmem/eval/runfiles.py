"""The files of an evaluation run directory: `run.json` and the append-only `results.jsonl`.

`results.jsonl` is written by one process, one line per finished episode, each flushed and
fsynced, so after a crash every newline-terminated line is a complete record. Only the bytes
after the last newline can be torn; `read_results(repair=True)` cuts them off so appending
continues on a clean line.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from navmem.errors import NavmemError
from navmem.eval.config import COMPARED_FIELDS, RUN_KEY_FIELD, describe_differences
from navmem.files import file_lock

RESULTS_NAME = "results.jsonl"
RUN_CONFIG_NAME = "run.json"
LOCK_NAME = "run.lock"


@contextlib.contextmanager
def run_lock(run_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on the run directory: two writers would record episodes twice.

    The kernel drops the lock when its holder dies, so a killed run never leaves it stale.
    """
    with file_lock(run_dir / LOCK_NAME, f"{run_dir}: another navmem eval is writing this run directory"):
        yield


def _strict(value: Any) -> Any:
    """Non-finite floats as the strings float() reads back ("Infinity"), so every line is strict JSON.

    An unreachable end has an infinite distance to the goal; `EpisodeResult.from_record` parses
    the fields with float(), which accepts these strings as it accepted JSON's non-standard tokens.
    """
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def append_record(fh: IO[bytes], record: dict[str, Any]) -> None:
    """Append one strict JSON line to an unbuffered binary file and make it durable before returning.

    The line goes to the file descriptor in one loop of writes (no buffer that could flush a
    line's tail later). When writing fails (a full disk), the file is cut back to its previous
    length, so no torn line is left for the next run, and the OSError is raised for the CLI's
    one-line report.
    """
    data = (json.dumps(_strict(record), allow_nan=False) + "\n").encode("utf-8")
    fd = fh.fileno()
    start = os.fstat(fd).st_size
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    except OSError:
        with contextlib.suppress(OSError):
            os.ftruncate(fd, start)
        raise


def check_run_config(run_dir: Path, expected: dict[str, Any]) -> None:
    """Refuse to resume into a run made with another agent, seed, budget, sensors or episode list."""
    config_path = run_dir / RUN_CONFIG_NAME
    results_path = run_dir / RESULTS_NAME
    if not config_path.exists():
        if results_path.exists() and results_path.stat().st_size > 0:
            raise NavmemError(f"{results_path}: results without {RUN_CONFIG_NAME}; not a navmem eval run")
        return
    try:
        found = json.loads(config_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise NavmemError(f"{config_path}: unreadable run config ({exc})") from None
    if not isinstance(found, dict):
        raise NavmemError(f"{config_path}: expected a JSON object")
    diffs = describe_differences(found, expected)
    if diffs:
        fields = sorted({d.split(":")[0].split(".")[0] for d in diffs}, key=COMPARED_FIELDS.index)
        raise NavmemError(
            f"{run_dir}: refusing to mix runs, this run directory was made with a different "
            f"{', '.join(fields)} ({'; '.join(diffs)}); use another --out"
        )


def read_results(
    path: Path, known_ids: set[str], repair: bool, run_key: str | None = None
) -> dict[str, dict[str, Any]]:
    """Finished records by episode id. A torn last line is ignored (and cut off if `repair`).

    A corrupt complete line, a duplicate id, an id outside the episode list or (given `run_key`)
    a line carrying another run's key is an error: the file was not written by this run.
    """
    if not path.exists():
        return {}
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1  # bytes after the last newline were never completed
    records: dict[str, dict[str, Any]] = {}
    for lineno, raw in enumerate(data[:end].splitlines(), start=1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw)
            episode_id = str(record["episode_id"])
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
            raise NavmemError(f"{path}:{lineno}: corrupt result line ({exc})") from None
        if run_key is not None and record.get(RUN_KEY_FIELD) != run_key:
            raise NavmemError(
                f"{path}:{lineno}: written by another run (run key {record.get(RUN_KEY_FIELD)!r}, this run "
                f"{run_key!r}: another agent spec, seed, budget or episode list); use another --out"
            )
        if episode_id not in known_ids:
            raise NavmemError(f"{path}:{lineno}: episode {episode_id!r} is not in the episode list")
        if episode_id in records:
            raise NavmemError(f"{path}:{lineno}: episode {episode_id!r} recorded twice")
        records[episode_id] = record
    if repair and end < len(data):
        with open(path, "r+b") as fh:
            fh.truncate(end)
            fh.flush()
            os.fsync(fh.fileno())
    return records
