"""The stock Qwen2.5-VL a navigator starts from, by hub id or path, and the image normalisation it expects."""

from __future__ import annotations

import torch
from torch import nn

from navmem.errors import NavmemError
from navmem.policies.astra.vision import QWEN_IMAGE_MEAN, QWEN_IMAGE_STD


def load_stock_vlm(source: str, dtype: torch.dtype | None = None) -> nn.Module:
    """A stock Qwen2.5-VL by hub id or path; NavmemError naming the source when it cannot be read."""
    from transformers import Qwen2_5_VLForConditionalGeneration

    kwargs = {"dtype": dtype} if dtype is not None else {}
    try:
        return Qwen2_5_VLForConditionalGeneration.from_pretrained(str(source), **kwargs)
    except (OSError, ValueError) as exc:
        raise NavmemError(f"cannot load Qwen2.5-VL from {str(source)!r}: {exc}") from exc


def qwen_normalisation(source: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Qwen's image mean/std from its preprocessor config when reachable, else the CLIP defaults."""
    try:
        from transformers import AutoImageProcessor

        proc = AutoImageProcessor.from_pretrained(source)
        return tuple(proc.image_mean), tuple(proc.image_std)
    except (OSError, ValueError, ImportError, AttributeError, TypeError):
        return QWEN_IMAGE_MEAN, QWEN_IMAGE_STD
