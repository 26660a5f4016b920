"""Astra checkpoints: the trainable weights in safetensors, the full config in config.json.

A checkpoint directory holds

    config.json          {"policy": "astra", "format_version", "config": AstraConfig, "vlm_config",
                          "backbone_config" (Hugging Face configs), "base_vocab_size"}; written last
    model.safetensors    `QwenNavigator.trainable_state()`: compressor, and the language model, LoRA
                         adapters or vision tower as far as they train
    tokenizer/           the navigator's tokenizer, when it has one

The frozen parts are not saved: loading rebuilds them from `config.base` (stock checkpoints by hub id
or path, or random weights from the recorded configs and seed) and then loads the trainable weights
over them. The directory is written under a temporary name beside the target and renamed into place,
so a reader sees a whole checkpoint or none; an existing checkpoint there is replaced, anything else
is refused.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from navmem.errors import NavmemError
from navmem.files import atomic_directory, atomic_write_text
from navmem.policies.astra.configuration import POLICY_NAME, AstraConfig
from navmem.policies.astra.modeling import QwenNavigator
from navmem.policies.astra.stock import load_stock_vlm
from navmem.policies.factory import CONFIG_FILE, read_checkpoint_config

WEIGHTS_FILE = "model.safetensors"
TOKENIZER_DIR = "tokenizer"
FORMAT_VERSION = 2
_TOP_KEYS = ("policy", "format_version", "config", "vlm_config", "backbone_config", "base_vocab_size")


def save_checkpoint(navigator: QwenNavigator, directory: str | Path) -> Path:
    """Write `navigator` as a checkpoint at `directory` (atomically: temp dir, then rename); returns it."""
    from safetensors.torch import save_file

    from navmem.policies.astra.processing import NavProcessor

    if not isinstance(navigator, QwenNavigator):
        raise NavmemError(f"an astra checkpoint saves a QwenNavigator, got {type(navigator).__name__}")
    target = Path(directory)
    if target.exists() and not (target.is_dir() and (not any(target.iterdir()) or (target / CONFIG_FILE).is_file())):
        raise NavmemError(f"{target} exists and is not a checkpoint directory; refusing to replace it")
    with atomic_directory(target, replace=True) as tmp:
        save_file(_unshared(navigator.trainable_state()), str(tmp / WEIGHTS_FILE), metadata={"policy": POLICY_NAME})
        if navigator.tokenizer is not None:
            NavProcessor(navigator.tokenizer).save_pretrained(tmp)
        meta = {
            "policy": POLICY_NAME,
            "format_version": FORMAT_VERSION,
            "config": navigator.config.to_json(),
            "vlm_config": navigator.vlm.config.to_dict(),
            "backbone_config": None if navigator.backbone is None else navigator.backbone.model.config.to_dict(),
            "base_vocab_size": navigator.base_vocab_size,
        }
        # written last: a directory with it is complete
        atomic_write_text(tmp / CONFIG_FILE, json.dumps(meta, indent=2, allow_nan=False))
    return target


def load_checkpoint(directory: str | Path, dtype: torch.dtype | None = None) -> QwenNavigator:
    """The navigator saved at `directory` (eval mode, its tokenizer attached when the checkpoint has one)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(directory)
    meta = read_checkpoint_config(path)
    source = str(path / CONFIG_FILE)
    if meta.get("policy") != POLICY_NAME:
        raise NavmemError(f"{source}: a checkpoint of policy {meta.get('policy')!r}, not {POLICY_NAME!r}")
    unknown = sorted(set(meta) - set(_TOP_KEYS))
    if unknown:
        raise NavmemError(f"{source}: unknown config keys {unknown}; valid keys: {list(_TOP_KEYS)}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise NavmemError(f"{source}: format_version {meta.get('format_version')!r}, this navmem reads {FORMAT_VERSION}")
    config = AstraConfig.from_json(meta.get("config"), source)
    navigator = _rebuild(meta, config, source, dtype)
    tokenizer_dir = path / TOKENIZER_DIR
    if tokenizer_dir.is_dir():
        from navmem.policies.astra.processing import NavProcessor

        navigator.fit_tokenizer(NavProcessor.from_pretrained(path).tokenizer)
    vocab = int(meta["vlm_config"].get("text_config", {}).get("vocab_size", navigator.base_vocab_size))
    if int(navigator.vlm.config.get_text_config().vocab_size) < vocab:
        navigator.vlm.resize_token_embeddings(vocab)
    weights = path / WEIGHTS_FILE
    if not weights.is_file():
        raise NavmemError(f"checkpoint {path}: no {WEIGHTS_FILE}")
    try:
        state = load_file(str(weights))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise NavmemError(f"{weights}: not a readable safetensors file ({str(exc).splitlines()[0][:120]})") from None
    expected = set(navigator.trainable_state())
    missing, unexpected = sorted(expected - set(state)), sorted(set(state) - expected)
    if missing or unexpected:
        raise NavmemError(f"{weights}: weights do not fit this config (missing {missing[:3]}, unexpected {unexpected[:3]})")
    try:
        navigator.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # shape mismatches
        raise NavmemError(f"{weights}: weights do not fit this config ({str(exc).splitlines()[-1].strip()[:160]})") from None
    if dtype is not None:
        navigator.to(dtype)
    return navigator.eval()


def _rebuild(meta: dict[str, Any], config: AstraConfig, source: str, dtype: torch.dtype | None) -> QwenNavigator:
    """The navigator with its frozen parts from `config.base` and freshly initialised trainable ones."""
    from transformers import AutoConfig, Qwen2_5_VLConfig

    if config.base.random_seed is None:
        vlm = load_stock_vlm(config.base.vlm, dtype)
        backbone = None
        if config.rate != 1:
            from navmem.policies.backbone import VisionBackbone

            backbone = VisionBackbone.from_pretrained(config.base.backbone, dtype=dtype)
        return QwenNavigator.build(vlm, backbone, config)
    vlm_data, bb_data = meta.get("vlm_config"), meta.get("backbone_config")
    if not isinstance(vlm_data, dict) or (config.rate != 1 and not isinstance(bb_data, dict)):
        raise NavmemError(f"{source}: a random base needs vlm_config and backbone_config objects")
    vlm_data = json.loads(json.dumps(vlm_data))  # a copy to edit
    base_vocab = meta.get("base_vocab_size")
    if isinstance(base_vocab, int) and not isinstance(base_vocab, bool) and base_vocab > 0:
        # the stock weights had this vocabulary; the grown rows come from the saved weights
        vlm_data.setdefault("text_config", {})["vocab_size"] = base_vocab
    try:
        vlm_config = Qwen2_5_VLConfig.from_dict(vlm_data)
        bb_config = None
        if config.rate != 1:
            bb_data = dict(bb_data)  # type: ignore[arg-type]
            bb_config = AutoConfig.for_model(bb_data.pop("model_type", ""), **bb_data)
    except (TypeError, ValueError, KeyError) as exc:
        raise NavmemError(f"{source}: unreadable model config ({exc})") from None
    from navmem.policies.astra.tiny import TINY_BACKBONE_SOURCE

    backbone = None
    if config.rate != 1 and config.base.backbone != TINY_BACKBONE_SOURCE:
        # a random language model on a pretrained tower (the tiny base on a vision run's tower): read it again
        from navmem.policies.backbone import VisionBackbone

        backbone, bb_config = VisionBackbone.from_pretrained(config.base.backbone, dtype=dtype), None
    return QwenNavigator.from_random(vlm_config, bb_config, config, backbone=backbone)


def _unshared(state: dict[str, Tensor]) -> dict[str, Tensor]:
    """Contiguous tensors, copying any that shares storage with another (tied embeddings): safetensors refuses those."""
    seen: set[int] = set()
    out = {}
    for name, value in state.items():
        value = value.detach()
        ptr = value.untyped_storage().data_ptr()
        out[name] = value.clone().contiguous() if ptr in seen else value.contiguous()
        seen.add(ptr)
    return out
