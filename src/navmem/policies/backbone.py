"""The vision backbone: frames in, a patch-feature grid out. Model-agnostic: any policy may use it.

The compression tokenizer (`navmem.policies.compression`) works on a dense grid of patch features.
`VisionBackbone` wraps any Hugging Face ViT that has a patch grid — DINOv3 (AstraNav-Memory's choice),
DINOv2 (with or without registers), SigLIP's vision tower — and returns `(N, C, H/p, W/p)` with the
CLS and register tokens removed. It is frozen by default (gradients off): AstraNav-Memory freezes the
backbone so that its semantics stay stable and training stays cheap; `unfreeze()` lets a random
one learn. Either way it stays in eval mode, and `train()` on a parent module must not flip it
back (BatchNorm-free ViTs do not care, dropout would).

Input frames are float RGB in [0, 1] (`frames_to_tensor` turns simulator observations, uint8
H×W×3, into that — the input convention of every policy); the backbone applies its own normalisation
(mean/std from its image processor when one is saved beside the weights, else the family's
published defaults).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from navmem.errors import NavmemError
from navmem.files import atomic_write_json

# Published normalisation of each family, used when no preprocessor_config.json sits beside the weights.
_IMAGENET = ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
_FAMILY_NORM: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "dinov3_vit": _IMAGENET,
    "dinov2": _IMAGENET,
    "dinov2_with_registers": _IMAGENET,
    "siglip_vision_model": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
    "siglip": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
}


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


def _model_class(model_type: str) -> type:
    """The transformers class that holds a patch-grid ViT of this model type."""
    import transformers as tf

    classes = {
        "dinov3_vit": tf.DINOv3ViTModel,
        "dinov2": tf.Dinov2Model,
        "dinov2_with_registers": tf.Dinov2WithRegistersModel,
        "siglip": tf.SiglipVisionModel,
        "siglip_vision_model": tf.SiglipVisionModel,
    }
    if model_type not in classes:
        raise NavmemError(
            f"backbone model_type {model_type!r} is not supported; expected one of {sorted(classes)}"
        )
    return classes[model_type]


class VisionBackbone(nn.Module):
    """An HF ViT (frozen unless `unfreeze()`d) returning patch grids `(N, C, H // p, W // p)` for frames in [0, 1]."""

    def __init__(
        self,
        model: nn.Module,
        image_mean: tuple[float, ...],
        image_std: tuple[float, ...],
        micro_batch: int = 16,
    ) -> None:
        """Wrap an already-built HF vision model; prefer `from_pretrained` / `from_config`."""
        super().__init__()
        self.model = model
        self.model_type: str = model.config.model_type
        patch = model.config.patch_size
        self.patch_size: int = int(patch[0] if isinstance(patch, (list, tuple)) else patch)
        self.hidden_size: int = int(model.config.hidden_size)
        self.micro_batch = int(micro_batch)
        if self.micro_batch < 1:
            raise NavmemError(f"backbone micro_batch must be >= 1, got {micro_batch}")
        # Persistent=False: normalisation is configuration, saved in backbone.json, not weights.
        self.register_buffer("image_mean", torch.tensor(image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("image_std", torch.tensor(image_std).view(1, 3, 1, 1), persistent=False)
        self.freeze()

    def freeze(self) -> None:
        """No weight trains and `forward` builds no graph (the default: AstraNav-Memory keeps its backbone frozen)."""
        self.trainable = False
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.model.eval()

    def unfreeze(self) -> None:
        """Let the weights train (gradients flow through `forward`); for random backbones only, where a
        frozen one would be noise: a pretrained backbone stays frozen, as AstraNav-Memory keeps DINOv3."""
        self.trainable = True
        for p in self.model.parameters():
            p.requires_grad_(True)

    def train(self, mode: bool = True) -> VisionBackbone:
        """Stay in eval mode whatever the parent asks (no dropout, fixed statistics), trainable or not."""
        super().train(False)
        return self

    # ----------------------------------------------------------------------------------- building
    @classmethod
    def from_config(cls, config: object, micro_batch: int = 16, seed: int = 0) -> VisionBackbone:
        """A randomly initialised backbone from an HF config (tests, benchmarks); seeded."""
        model_cls = _model_class(config.model_type)  # type: ignore[attr-defined]
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            model = model_cls(config)
        mean, std = _FAMILY_NORM[config.model_type]  # type: ignore[attr-defined]
        return cls(model, mean, std, micro_batch=micro_batch)

    @classmethod
    def from_pretrained(
        cls, path_or_hub_id: str | Path, micro_batch: int = 16, dtype: torch.dtype | None = None
    ) -> VisionBackbone:
        """Load a backbone by local path or hub id with its own normalisation, optionally in `dtype`."""
        from transformers import AutoConfig

        source = str(path_or_hub_id)
        try:
            config = AutoConfig.from_pretrained(source)
        except (OSError, ValueError) as exc:
            raise NavmemError(f"cannot load backbone config from {source!r}: {exc}") from exc
        model_cls = _model_class(config.model_type)
        from safetensors import SafetensorError

        from transformers.utils import logging as hf_logging

        kwargs = {"dtype": dtype} if dtype is not None else {}
        bar = hf_logging.is_progress_bar_enabled()
        hf_logging.disable_progress_bar()  # a "Loading weights" bar per evaluation worker is noise in its log
        try:
            model, info = model_cls.from_pretrained(source, output_loading_info=True, **kwargs)
        except (OSError, ValueError, SafetensorError) as exc:  # SafetensorError: truncated or damaged weights
            raise NavmemError(f"cannot load backbone weights from {source!r}: {exc}") from exc
        finally:
            if bar:
                hf_logging.enable_progress_bar()
        # transformers fills tensors the file lacks with random ones and only warns: refuse instead,
        # or a half-empty file would pass for a pretrained tower.
        if info.get("missing_keys"):
            missing = sorted(info["missing_keys"])
            raise NavmemError(
                f"backbone weights in {source!r} lack {len(missing)} tensors of a {config.model_type} model "
                f"(e.g. {missing[0]!r})"
            )
        mean, std = load_normalisation(source, config.model_type)
        return cls(model, mean, std, micro_batch=micro_batch)

    def save_pretrained(self, path: str | Path) -> None:
        """Save weights (safetensors), HF config and normalisation into directory `path`."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.model.save_pretrained(path)
        meta = {
            "image_mean": self.image_mean.flatten().tolist(),
            "image_std": self.image_std.flatten().tolist(),
            "micro_batch": self.micro_batch,
        }
        atomic_write_json(path / "backbone.json", meta)

    # ----------------------------------------------------------------------------------- geometry
    def grid_size(self, height: int, width: int) -> tuple[int, int]:
        """Patch grid (Hp, Wp) for a frame: the patch conv floors partial patches away."""
        return height // self.patch_size, width // self.patch_size

    # ----------------------------------------------------------------------------------- forward
    def forward(self, frames: Tensor) -> Tensor:
        """Frames (N, 3, H, W) float in [0, 1] → patch features (N, C, H // p, W // p); no graph unless
        `unfreeze`d."""
        with torch.set_grad_enabled(self.trainable and torch.is_grad_enabled()):
            return self._features(frames)

    def _features(self, frames: Tensor) -> Tensor:
        if frames.ndim != 4 or frames.shape[1] != 3:
            raise NavmemError(f"backbone expects frames (N, 3, H, W), got shape {tuple(frames.shape)}")
        n, _, h, w = frames.shape
        hp, wp = self.grid_size(h, w)
        if hp < 1 or wp < 1:
            raise NavmemError(f"frame {h}x{w} is smaller than one backbone patch ({self.patch_size} px)")
        dtype = next(self.model.parameters()).dtype
        outs: list[Tensor] = []
        # Micro-batching bounds the activation memory of long frame histories.
        for start in range(0, n, self.micro_batch):
            chunk = frames[start : start + self.micro_batch].to(dtype)
            pixels = (chunk - self.image_mean.to(chunk)) / self.image_std.to(chunk)
            kwargs = {"interpolate_pos_encoding": True} if self.model_type.startswith("siglip") else {}
            tokens = self.model(pixel_values=pixels, **kwargs).last_hidden_state
            # CLS and register tokens come first in every supported family; keep the patch tail.
            prefix = tokens.shape[1] - hp * wp
            if prefix < 0:
                raise NavmemError(
                    f"backbone returned {tokens.shape[1]} tokens for a {hp}x{wp} patch grid ({h}x{w} frame)"
                )
            patches = tokens[:, prefix:, :]
            outs.append(patches.transpose(1, 2).reshape(chunk.shape[0], self.hidden_size, hp, wp))
        return torch.cat(outs, dim=0)


def load_normalisation(source: str | Path, model_type: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Mean/std from `save_pretrained`'s backbone.json, else the image processor, else the family's defaults."""
    source = str(source)
    saved = Path(source) / "backbone.json"
    if saved.is_file():
        try:
            meta = json.loads(saved.read_text())
            return tuple(float(v) for v in meta["image_mean"]), tuple(float(v) for v in meta["image_std"])
        except (ValueError, KeyError, TypeError) as exc:
            raise NavmemError(f"{saved}: not a backbone description ({exc})") from None
    try:
        from transformers import AutoImageProcessor

        proc = AutoImageProcessor.from_pretrained(source)
        mean, std = getattr(proc, "image_mean", None), getattr(proc, "image_std", None)
        if mean is not None and std is not None and len(mean) == 3 and len(std) == 3:
            return tuple(float(v) for v in mean), tuple(float(v) for v in std)
    except (OSError, ValueError, ImportError):
        pass
    if model_type not in _FAMILY_NORM:
        raise NavmemError(f"no normalisation known for backbone {source!r} (model_type {model_type!r})")
    return _FAMILY_NORM[model_type]
