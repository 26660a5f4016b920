"""What determines an evaluation's results, and how a run directory records it.

`EvalConfig` holds the agent spec (name, checkpoint, options), the run seed, the step budget and the
sensor config. `run.json` records all of it, the checkpoint both as given and as a content hash
of its files (so retraining into the same directory is noticed), plus a hash of the episode list.
`run_key` condenses the compared fields into a short string that every results line carries, so
a results.jsonl written by another spec or for another episode list is recognised line by line,
even when run.json was replaced or copied from elsewhere.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from navmem import __version__
from navmem.agents.base import AgentSpec
from navmem.errors import NavmemError
from navmem.sim.base import SimConfig

# Fields of run.json that must agree for two invocations to share a results file (in message order).
COMPARED_FIELDS = (
    "agent", "checkpoint", "checkpoint_sha256", "options", "seed", "max_steps", "sim", "episodes_sha256",
    "max_steps_per_subgoal",
)  # fmt: skip
# Compared fields added later: left out of run.json and of the run key while unset, so runs made
# before they existed keep their keys and resume.
OPTIONAL_FIELDS = ("max_steps_per_subgoal",)
RUN_KEY_FIELD = "run_key"
RUN_KEY_LENGTH = 16  # hex digits: 64 bits, ample to tell runs apart, short enough for every line

_CHUNK = 1 << 20


@dataclass(frozen=True)
class EvalConfig:
    """Everything that determines an evaluation's results (the worker count does not).

    `agent` is an `AgentSpec`; a bare name is accepted as shorthand for `AgentSpec(name)`.
    """

    agent: AgentSpec
    seed: int = 0
    max_steps: int = 500
    sim: SimConfig = field(default_factory=SimConfig)
    max_steps_per_subgoal: int | None = None  # a sub-goal's own budget (lifelong); None: only `max_steps`
    # the checkpoint's content hash when the checkpoint is not on this machine (a served agent: the
    # server's hash of it); None: hashed here from `agent.checkpoint`
    checkpoint_sha256: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.agent, str):
            object.__setattr__(self, "agent", AgentSpec(self.agent))
        if not isinstance(self.agent, AgentSpec):
            raise NavmemError(f"EvalConfig.agent must be an AgentSpec or a name, got {type(self.agent).__name__}")
        if not isinstance(self.agent.name, str) or not self.agent.name:
            raise NavmemError(f"agent name must be a non-empty string, got {self.agent.name!r}")
        for key, value in self.agent.options.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise NavmemError(f"agent option {key!r}={value!r}: options are strings (key=value)")
        # Options are recorded sorted; a plain dict keeps the dataclass comparable and picklable.
        options = dict(sorted(self.agent.options.items()))
        object.__setattr__(self, "agent", AgentSpec(self.agent.name, self.agent.checkpoint, options))


def checkpoint_sha256(checkpoint: str | os.PathLike[str]) -> str:
    """sha256 over a checkpoint's files: each relative path, size and content, in sorted path order.

    A checkpoint is a file or a directory; a missing one is a NavmemError naming it. A training run
    stands for the step checkpoint its `latest` names (not its data, logs and evaluations).
    """
    from navmem.policies.loading import CHECKPOINTS_DIR, LATEST

    root = Path(checkpoint)
    if (root / CHECKPOINTS_DIR / LATEST).exists():
        root = (root / CHECKPOINTS_DIR / LATEST).resolve()
    if not root.exists():
        raise NavmemError(f"--checkpoint {checkpoint}: no such file or directory")
    if root.is_file():
        files = [(root.name, root)]
    elif root.is_dir():
        files = sorted(
            (p.relative_to(root).as_posix(), p) for p in root.rglob("*") if p.is_file()
        )
        if not files:
            raise NavmemError(f"--checkpoint {checkpoint}: the directory holds no files")
    else:
        raise NavmemError(f"--checkpoint {checkpoint}: not a file or directory")
    digest = hashlib.sha256()
    try:
        for name, path in files:
            digest.update(f"{name}\0{path.stat().st_size}\0".encode())
            with open(path, "rb") as fh:
                while chunk := fh.read(_CHUNK):
                    digest.update(chunk)
    except OSError as exc:
        raise NavmemError(f"--checkpoint {checkpoint}: unreadable ({exc.strerror}: {exc.filename})") from None
    return digest.hexdigest()


def spec_record(spec: AgentSpec, sha256: str | None = None) -> dict[str, Any]:
    """The spec's fields of run.json: name, checkpoint as given, its content hash (`sha256` when the
    checkpoint lies elsewhere, else hashed here), sorted options."""
    if sha256 is None and spec.checkpoint is not None:
        sha256 = checkpoint_sha256(spec.checkpoint)
    return {
        "agent": spec.name,
        "checkpoint": spec.checkpoint,
        "checkpoint_sha256": sha256 if spec.checkpoint is not None else None,
        "options": dict(sorted(spec.options.items())),
    }


def run_key(record: Mapping[str, Any]) -> str:
    """The short key of a run: a hash of its compared run.json fields (canonical JSON)."""
    compared = {k: record.get(k) for k in COMPARED_FIELDS
                if k not in OPTIONAL_FIELDS or record.get(k) is not None}
    text = json.dumps(compared, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:RUN_KEY_LENGTH]


def run_config_record(config: EvalConfig, digest: str, num_episodes: int) -> dict[str, Any]:
    """The `run.json` payload; every compared field is checked on resume (the version is not)."""
    record: dict[str, Any] = {
        **spec_record(config.agent, config.checkpoint_sha256),
        "seed": config.seed,
        "max_steps": config.max_steps,
        "sim": asdict(config.sim),
        "episodes_sha256": digest,
        "num_episodes": num_episodes,
        "navmem_version": __version__,
    }
    if config.max_steps_per_subgoal is not None:
        record["max_steps_per_subgoal"] = config.max_steps_per_subgoal
    # JSON turns tuples into lists: the key is computed on what run.json will hold once read back.
    record[RUN_KEY_FIELD] = run_key(json.loads(json.dumps(record)))
    return record


def _show(value: Any) -> str:
    return json.dumps(value, sort_keys=True) if isinstance(value, (dict, list)) else str(value)


def describe_differences(found: Mapping[str, Any], expected: Mapping[str, Any]) -> list[str]:
    """'field: was != now' for each compared field that differs (nested dicts field by field)."""
    want = json.loads(json.dumps({k: expected.get(k) for k in COMPARED_FIELDS}))
    out = []
    for key in COMPARED_FIELDS:
        a, b = found.get(key), want[key]
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            for sub in sorted(set(a) | set(b)):
                if a.get(sub) != b.get(sub):
                    out.append(f"{key}.{sub}: {_show(a.get(sub))} != {_show(b.get(sub))}")
        else:
            out.append(f"{key}: {_show(a)} != {_show(b)}")
    return out
