"""Digest of what a small baseline evaluation, a dataset generation and a toy training run write.

`tests/golden/test_golden.py` runs the same commands and compares with `digest.json`, which was
written by this script before the code was reorganised: a refactor that changes a byte of
behaviour fails it. Fields that are timings by nature (seconds, samples/s) are left out.

    python tests/golden/capture.py OUT_DIR > tests/golden/digest.json
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

TIMING_KEYS = {"seconds", "samples_per_s", "wall_s", "elapsed_s", "throughput", "samples_per_min"}


def commands(navmem: str) -> list[list[str]]:
    """The commands whose outputs are digested, in order (later ones read earlier outputs)."""
    return [
        [navmem, "episodes", "--houses", "0:40", "--per-house", "1", "--split", "val_unseen",
         "--out", "ep", "--size", "64"],
        [navmem, "eval", "--agent", "frontier", "--episodes", "ep/episodes.json.gz",
         "--out", "ev_frontier", "--max-steps", "300"],
        [navmem, "eval", "--agent", "random", "--episodes", "ep/episodes.json.gz",
         "--out", "ev_random", "--max-steps", "100"],
        [navmem, "generate", "vlmb", "--houses", "0:2", "--out", "gen_vlmb", "--workers", "1"],
        [navmem, "train", "toy-cpu", "--out", "toy", "--set", "train.steps=20",
         "--set", "data.houses=0:2", "--quiet"],
    ]


def _strip_timings(value):
    if isinstance(value, dict):
        return {k: _strip_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [_strip_timings(v) for v in value]
    return value


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _json_sha(path: Path) -> str:
    """Hash of a JSON file's content without its timing fields, keys sorted."""
    data = _strip_timings(json.loads(path.read_text()))
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def _jsonl_sha(path: Path) -> str:
    rows = [_strip_timings(json.loads(line)) for line in path.read_text().splitlines() if line]
    return hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()


def _weights_sha(run: Path) -> str:
    """Hash of the trained tensors of a run's newest checkpoint (names, dtypes, shapes, values).

    Tensors rather than file bytes, so that a checkpoint layout that stores the same weights under
    another file name or header order still compares equal; the values must match to the bit.
    """
    from safetensors.numpy import load_file

    steps = sorted(p for p in (run / "checkpoints").iterdir() if p.is_dir() and p.name.isdigit())
    newest = steps[-1]
    files = sorted((newest / "pretrained_model").glob("*.safetensors")) or sorted(
        newest.glob("*.safetensors"))
    if not files:
        raise FileNotFoundError(f"{newest}: no policy weights")
    h = hashlib.sha256()
    for file in files:
        for name, array in sorted(load_file(str(file)).items()):
            h.update(f"{name}:{array.dtype}:{array.shape};".encode())
            h.update(array.tobytes())
    return h.hexdigest()


def digest(out: Path) -> dict[str, str]:
    """Content hashes of everything the commands wrote that must not change."""
    result = {
        "episodes": _sha(out / "ep/episodes.json.gz"),
        "eval_frontier_results": _jsonl_sha(out / "ev_frontier/results.jsonl"),
        "eval_random_results": _jsonl_sha(out / "ev_random/results.jsonl"),
        "eval_frontier_aggregate": _json_sha(out / "ev_frontier/metrics.json"),
        "eval_random_aggregate": _json_sha(out / "ev_random/metrics.json"),
        "toy_weights": _weights_sha(out / "toy"),
        "toy_eval": _json_sha(out / "toy/eval.json"),
        "toy_losses": _jsonl_sha(out / "toy/metrics.jsonl"),
    }
    for shard in sorted((out / "gen_vlmb/data").iterdir()):
        for table in sorted(shard.glob("*.parquet")):
            result[f"vlmb/{shard.name}/{table.name}"] = _sha(table)
    return result


def run_all(out: Path, navmem: str) -> dict[str, str]:
    out.mkdir(parents=True, exist_ok=True)
    for cmd in commands(navmem):
        subprocess.run(cmd, cwd=out, check=True, capture_output=True, text=True)
    return digest(out)


if __name__ == "__main__":
    navmem = str(Path(sys.executable).with_name("navmem"))
    print(json.dumps(run_all(Path(sys.argv[1]), navmem), indent=1, sort_keys=True))
