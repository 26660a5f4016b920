"""Save and load a whole hierarchical-memory policy: one directory, written under a temporary name.

Layout of a checkpoint directory::

    model.safetensors   every weight of the policy (stock LLaVA-OneVision under `llava.`, then the
                        memory's `slot_mlp.`, `time_embedding.`, `segment_embedding.`)
    tokenizer.json ...  the tokenizer (`save_pretrained`)
    config.json         {"policy": "hiermem", "format": 1, "hiermem": {...}, "llava": {...},
                         "weights_blake2b": "..."} — written last, so its presence means the rest is
                        complete, and the digest catches a truncated or altered weights file

A missing, corrupt or truncated checkpoint, or one of another policy, is a one-line NavmemError.
`policy_from_llava` starts a policy from a stock LLaVA-OneVision directory (the pretrained path).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from navmem.errors import NavmemError
from navmem.files import atomic_directory, atomic_write_text
from navmem.policies.factory import read_checkpoint_config as read_config_json
from navmem.policies.hiermem.configuration import HierMemConfig

POLICY_NAME = "hiermem"
FORMAT = 1
WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def _digest(path: Path) -> str:
    h = hashlib.blake2b(digest_size=32)
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(policy: Any, directory: str | Path) -> Path:
    """Write `policy` to `directory` atomically (temp dir, then rename; an old one is replaced whole)."""
    from safetensors.torch import save_model

    path = Path(directory)
    if any("lora_" in name for name, _ in policy.named_parameters()):
        raise NavmemError(f"{path}: the policy carries LoRA adapters; merge them (merge_and_unload) before saving")
    with atomic_directory(path, replace=True) as tmp:
        save_model(policy, str(tmp / WEIGHTS))  # drops duplicate names of tied tensors
        policy.processor.save_pretrained(tmp)
        meta = {
            "policy": POLICY_NAME,
            "format": FORMAT,
            "hiermem": policy.config.to_dict(),
            "llava": policy.llava.config.to_dict(),
            "weights_blake2b": _digest(tmp / WEIGHTS),
        }
        atomic_write_text(tmp / CONFIG, json.dumps(meta, indent=2, sort_keys=True))  # last: marks it complete
    return path


def read_checkpoint_config(directory: str | Path) -> dict[str, Any]:
    """config.json of a hiermem checkpoint, checked for kind and format (no weights read)."""
    meta = read_config_json(directory)  # the directory, the file, JSON, an object: as for every family
    cfg_path = Path(directory) / CONFIG
    policy = meta.get("policy")
    if policy != POLICY_NAME:
        raise NavmemError(f"{cfg_path}: a checkpoint of policy {policy!r}, not {POLICY_NAME!r}")
    if meta.get("format") != FORMAT:
        raise NavmemError(f"{cfg_path}: format {meta.get('format')!r}, this navmem reads format {FORMAT}")
    for key in ("hiermem", "llava", "weights_blake2b"):
        if key not in meta:
            raise NavmemError(f"{cfg_path}: field {key!r} missing")
    return meta


def load_checkpoint(directory: str | Path, device: str = "cpu") -> Any:
    """The `HierMemPolicy` saved by `save_checkpoint`, in eval mode on `device`."""
    import torch
    from safetensors import SafetensorError
    from safetensors.torch import load_model
    from transformers import LlavaOnevisionConfig, LlavaOnevisionForConditionalGeneration

    from navmem.policies.hiermem.modeling import HierMemPolicy
    from navmem.policies.hiermem.processing import HierMemProcessor

    path = Path(directory)
    meta = read_checkpoint_config(path)
    config = HierMemConfig.from_dict(meta["hiermem"], where=f"{path / CONFIG}: hiermem")
    weights = path / WEIGHTS
    if not weights.is_file():
        raise NavmemError(f"{weights}: missing")
    if _digest(weights) != meta["weights_blake2b"]:
        raise NavmemError(f"{weights}: contents do not match config.json's digest (truncated or altered)")
    try:
        llava_config = LlavaOnevisionConfig.from_dict(meta["llava"])
    except (TypeError, ValueError, KeyError) as exc:
        raise NavmemError(f"{path / CONFIG}: bad llava config ({exc})") from None
    tokenizer = HierMemProcessor.load_tokenizer(path)
    processor = HierMemProcessor(tokenizer, config, llava_config)
    with torch.random.fork_rng(devices=[]):
        llava = LlavaOnevisionForConditionalGeneration(llava_config)
    policy = HierMemPolicy(llava, config, processor)
    try:
        missing, unexpected = load_model(policy, str(weights), strict=False, device="cpu")
    except (SafetensorError, OSError, RuntimeError) as exc:
        raise NavmemError(f"{weights}: unreadable weights ({type(exc).__name__})") from None
    tied = {k for k in missing if k == "llava.lm_head.weight" and llava_config.tie_word_embeddings}
    if set(missing) - tied or unexpected:
        absent = sorted(set(missing) - tied)
        what = f"missing {absent[0]!r}" if absent else f"unexpected {sorted(unexpected)[0]!r}"
        raise NavmemError(f"{weights}: weights do not match the saved config ({what})")
    return policy.to(device).eval()


def policy_from_llava(source: str | Path, config: HierMemConfig, seed: int = 0, **kwargs: Any) -> Any:
    """A policy on a stock LLaVA-OneVision directory (weights + tokenizer, local files only).

    The memory modules start as the identity on the mean (slots) and zero (embeddings), so the
    untrained policy is the pretrained model with pooled history tokens.
    """
    from transformers import AutoTokenizer, LlavaOnevisionForConditionalGeneration

    from navmem.policies.hiermem.modeling import HierMemPolicy
    from navmem.policies.hiermem.processing import HierMemProcessor

    path = Path(source)
    if not path.is_dir():
        raise NavmemError(f"{path}: no such LLaVA-OneVision directory (weights cannot be downloaded here)")
    try:
        llava = LlavaOnevisionForConditionalGeneration.from_pretrained(str(path), local_files_only=True, **kwargs)
        tokenizer = AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError) as exc:
        raise NavmemError(f"{path}: not a LLaVA-OneVision checkpoint ({type(exc).__name__})") from None
    size = int(llava.config.vision_config.image_size)
    if config.frame_size != size:
        config = config.replace(frame_size=size)
    processor = HierMemProcessor(tokenizer, config, llava.config)
    return HierMemPolicy(llava, config, processor, seed=seed)
