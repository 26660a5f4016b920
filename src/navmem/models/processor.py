"""Preprocessing beside the navigator: frames to tensors, Qwen's pixel patches, the tokenizer.

The model takes frames as float RGB in [0, 1], shape (N, 3, H, W); `frames_to_tensor` turns simulator
observations (uint8 H×W×3) into that. At rate 1 the navigator feeds raw pixels to Qwen's own patch
embedding; `qwen_pixel_patches` prepares them exactly as `Qwen2VLImageProcessor` does — resize to the
`smart_resize` size (bicubic), normalise with Qwen's CLIP mean/std, cut 14×14 patches, repeat each
patch over the temporal patch of 2 — but returns them in *raster* order (the navigator regroups them
into merger windows itself, the same way it does for compressed grids).

`NavProcessor` bundles the tokenizer; `from_pretrained` loads a real one (e.g. Qwen2.5-VL's) and adds
the `<coordinate>` tags when missing.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from navmem.errors import NavmemError
from navmem.memory.compressor import QWEN_MAX_PIXELS, QWEN_MIN_PIXELS, qwen_resized_size

# OPENAI CLIP normalisation, which Qwen2.5-VL's image processor uses.
QWEN_IMAGE_MEAN = (0.48145466, 0.4578275, 0.40821073)
QWEN_IMAGE_STD = (0.26862954, 0.26130258, 0.27577711)
COORDINATE_TAGS = ("<coordinate>", "</coordinate>")


def frames_to_tensor(rgb: np.ndarray | Sequence[np.ndarray]) -> Tensor:
    """uint8 RGB frames, (H, W, 3) or (N, H, W, 3) or a list of (H, W, 3) → float (N, 3, H, W) in [0, 1]."""
    arr = np.stack(list(rgb)) if not isinstance(rgb, np.ndarray) else rgb
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise NavmemError(f"frames must be (H, W, 3) or (N, H, W, 3) RGB, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise NavmemError(f"frames must be uint8 RGB, got dtype {arr.dtype}")
    return torch.from_numpy(np.ascontiguousarray(arr)).permute(0, 3, 1, 2).float() / 255.0


def qwen_pixel_patches(
    frames: Tensor,
    image_mean: Sequence[float] = QWEN_IMAGE_MEAN,
    image_std: Sequence[float] = QWEN_IMAGE_STD,
    patch_size: int = 14,
    temporal_patch_size: int = 2,
    merge_size: int = 2,
    min_pixels: int = QWEN_MIN_PIXELS,
    max_pixels: int = QWEN_MAX_PIXELS,
) -> tuple[Tensor, tuple[int, int]]:
    """Frames (N, 3, H, W) in [0, 1] → (N·Hp·Wp, 3·T·P·P) flattened patches in raster order, (Hp, Wp).

    The flattening of each patch is (channel, temporal, row, col), what Qwen's Conv3d patch embed reads.
    """
    n, c, h, w = frames.shape
    rh, rw = qwen_resized_size(h, w, patch_size * merge_size, min_pixels, max_pixels)
    x = frames
    if (rh, rw) != (h, w):
        # Qwen resizes with bicubic on the 0-255 image and clips; do the same in [0, 1].
        x = F.interpolate(x, size=(rh, rw), mode="bicubic", align_corners=False, antialias=True).clamp(0.0, 1.0)
    mean = torch.tensor(image_mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(image_std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    x = (x - mean) / std
    hp, wp = rh // patch_size, rw // patch_size
    p = patch_size
    x = x.reshape(n, c, hp, p, wp, p).permute(0, 2, 4, 1, 3, 5)  # (n, hp, wp, c, p, p)
    x = x.unsqueeze(4).expand(-1, -1, -1, -1, temporal_patch_size, -1, -1)
    return x.reshape(n * hp * wp, c * temporal_patch_size * p * p), (hp, wp)


class NavProcessor:
    """The tokenizer a navigator speaks, plus frame conversion. Saved and loaded beside the model."""

    def __init__(self, tokenizer: Any) -> None:
        """Wrap a Hugging Face tokenizer that knows Qwen's special tokens."""
        for token in ("<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>", "<|image_pad|>"):
            if tokenizer.convert_tokens_to_ids(token) in (None, tokenizer.unk_token_id):
                raise NavmemError(f"tokenizer lacks Qwen's special token {token!r}")
        missing = [t for t in COORDINATE_TAGS if t not in tokenizer.get_vocab()]
        if missing:
            tokenizer.add_tokens(missing)
        self.tokenizer = tokenizer

    @property
    def image_token_id(self) -> int:
        """Id of `<|image_pad|>`, the placeholder visual tokens replace."""
        return int(self.tokenizer.convert_tokens_to_ids("<|image_pad|>"))

    def frames(self, rgb: np.ndarray | Sequence[np.ndarray]) -> Tensor:
        """Observation frames → the navigator's float (N, 3, H, W) input."""
        return frames_to_tensor(rgb)

    @classmethod
    def from_pretrained(cls, path_or_hub_id: str | Path) -> NavProcessor:
        """Load the tokenizer of a checkpoint (navmem's or a stock Qwen2.5-VL one)."""
        from transformers import AutoTokenizer

        path = Path(path_or_hub_id)
        source = path / "tokenizer" if (path / "tokenizer").is_dir() else path_or_hub_id
        try:
            tokenizer = AutoTokenizer.from_pretrained(str(source))
        except (OSError, ValueError) as exc:
            raise NavmemError(f"cannot load a tokenizer from {str(source)!r}: {exc}") from exc
        return cls(tokenizer)

    def save_pretrained(self, path: str | Path) -> None:
        """Save the tokenizer into `path/tokenizer`."""
        out = Path(path) / "tokenizer"
        out.mkdir(parents=True, exist_ok=True)
        self.tokenizer.save_pretrained(str(out))
        (out / "navmem_processor.json").write_text(json.dumps({"coordinate_tags": list(COORDINATE_TAGS)}))
