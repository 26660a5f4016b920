"""The compressed-memory navigator: frozen backbone → compression tokenizer → stock Qwen2.5-VL.

`QwenNavigator` is composed, not subclassed: `.vlm` is a stock `Qwen2_5_VLForConditionalGeneration`
whose vision blocks, 2×2 merger and language model are untouched; `.backbone` (frozen DINOv3 or
another patch-grid ViT) and `.compressor` (`navmem.memory.compressor.CompressionTokenizer`) replace
only Qwen's patch embedding. A compressed grid enters Qwen's first vision block in the merger-window
order the stock processor would have produced, with the grid's own `grid_thw`, so the vision blocks'
window attention, 2-D rotary positions and merger behave exactly as for a real image of that grid.
At rate 1 there is no backbone/compressor: raw pixels go through Qwen's own patch embedding.

The prompt is built in segments (system+instruction, one (pose, frame) per step, the question), and
`segment_embeddings` places any segment at an M-RoPE position, the way `get_rope_index` numbers it:
text advances one per token; an image of merged grid (h, w) starting at p gets (t, row, col) =
(p, p + i, p + j) and the next segment starts at p + max(h, w). The streaming memory appends segments
to a KV cache with `lm_forward`.

What trains (`configure_training`): the compressor always; the language model fully, via LoRA
(peft, injected in place) or not at all; Qwen's vision tower optionally; the backbone never.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import LongTensor, Tensor, nn
from transformers.modeling_outputs import CausalLMOutputWithPast

from navmem.errors import NavmemError
from navmem.memory.compressor import (
    QWEN_MAX_PIXELS,
    QWEN_MIN_PIXELS,
    CompressionTokenizer,
    blocks_for_rate,
    merge_order,
    run_vision_tower,
    seeded_compressor,
    vision_grid,
)
from navmem.models.backbone import DEFAULT_BACKBONE_ID, FrozenBackbone
from navmem.models.processor import QWEN_IMAGE_MEAN, QWEN_IMAGE_STD, NavProcessor, qwen_pixel_patches

DEFAULT_VLM_ID = "Qwen/Qwen2.5-VL-3B-Instruct"
FORMAT_VERSION = 1
LM_MODES = ("full", "lora", "frozen")


@dataclass(frozen=True)
class NavigatorConfig:
    """Everything besides weights that a navigator checkpoint needs (saved as navigator.json)."""

    rate: int = 16
    hidden_channels: int | None = None  # compressor width; None = backbone width
    frame_size: tuple[int, int] | None = None  # (H, W) every frame must have; None = any size
    lm_training: str = "full"  # "full" | "lora" | "frozen"
    train_vision: bool = False  # Qwen's vision blocks + merger (and patch embed at rate 1)
    lora_rank: int = 16
    lora_alpha: int = 32
    lora_dropout: float = 0.0
    lora_targets: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
    qwen_image_mean: tuple[float, ...] = QWEN_IMAGE_MEAN
    qwen_image_std: tuple[float, ...] = QWEN_IMAGE_STD
    min_pixels: int = QWEN_MIN_PIXELS
    max_pixels: int = QWEN_MAX_PIXELS
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Validate the enumerations early, naming the bad value."""
        blocks_for_rate(self.rate)
        if self.lm_training not in LM_MODES:
            raise NavmemError(f"lm_training {self.lm_training!r} is not one of {LM_MODES}")
        if self.frame_size is not None:
            object.__setattr__(self, "frame_size", (int(self.frame_size[0]), int(self.frame_size[1])))

    @classmethod
    def from_json(cls, data: dict[str, Any], source: str) -> NavigatorConfig:
        """Parse navigator.json; NavmemError naming `source` on unknown or missing fields."""
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known - {"format_version"}
        if unknown:
            raise NavmemError(f"{source}: unknown navigator fields {sorted(unknown)}")
        data = {k: v for k, v in data.items() if k in known}
        for key in ("lora_targets", "qwen_image_mean", "qwen_image_std"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data)


class QwenNavigator(nn.Module):
    """Backbone + compression tokenizer + stock Qwen2.5-VL, with segment-wise prompt embedding."""

    def __init__(
        self,
        vlm: nn.Module,
        backbone: FrozenBackbone | None,
        compressor: CompressionTokenizer | None,
        config: NavigatorConfig,
    ) -> None:
        """Compose already-built parts; most callers want `build`, `from_base` or `from_pretrained`."""
        super().__init__()
        if (config.rate == 1) != (compressor is None) or (config.rate == 1) != (backbone is None):
            raise NavmemError(f"rate {config.rate} needs {'no' if config.rate == 1 else 'a'} backbone and compressor")
        self.vlm = vlm
        self.backbone = backbone
        self.compressor = compressor
        self.config = config
        self.rate: int = config.rate
        vcfg = vlm.config.vision_config
        self.merge_size: int = int(vcfg.spatial_merge_size)
        self.image_token_id: int = int(vlm.config.image_token_id)
        if compressor is not None and compressor.out_channels != vcfg.hidden_size:
            raise NavmemError(
                f"compressor emits {compressor.out_channels} channels but Qwen's vision blocks take {vcfg.hidden_size}"
            )
        self._lora = False
        self.configure_training(config.lm_training, config.train_vision)

    # ------------------------------------------------------------------------------- building
    @classmethod
    def build(
        cls, vlm: nn.Module, backbone: FrozenBackbone | None, rate: int = 16, seed: int = 0, **config: Any
    ) -> QwenNavigator:
        """A navigator around `vlm` with a freshly initialised compressor (weights from `seed`)."""
        cfg = NavigatorConfig(rate=rate, **config)
        compressor = None
        if rate != 1:
            if backbone is None:
                raise NavmemError(f"rate {rate} needs a backbone")
            compressor = seeded_compressor(
                backbone.hidden_size, int(vlm.config.vision_config.hidden_size), rate, cfg.hidden_channels, seed
            )
            dtype = next(vlm.parameters()).dtype
            compressor.to(dtype)
        return cls(vlm, backbone, compressor, cfg)

    @classmethod
    def from_base(
        cls,
        vlm: str | Path = DEFAULT_VLM_ID,
        rate: int = 16,
        backbone: str | Path = DEFAULT_BACKBONE_ID,
        seed: int = 0,
        dtype: torch.dtype | None = None,
        **config: Any,
    ) -> QwenNavigator:
        """Start training: stock Qwen2.5-VL and backbone checkpoints (paths or hub ids), new compressor."""
        from transformers import Qwen2_5_VLForConditionalGeneration

        kwargs = {"dtype": dtype} if dtype is not None else {}
        try:
            model = Qwen2_5_VLForConditionalGeneration.from_pretrained(str(vlm), **kwargs)
        except (OSError, ValueError) as exc:
            raise NavmemError(f"cannot load Qwen2.5-VL from {str(vlm)!r}: {exc}") from exc
        bb = FrozenBackbone.from_pretrained(backbone, **kwargs) if rate != 1 else None
        mean, std = _qwen_normalisation(str(vlm))
        config.setdefault("qwen_image_mean", mean)
        config.setdefault("qwen_image_std", std)
        return cls.build(model, bb, rate=rate, seed=seed, **config)

    # ------------------------------------------------------------------------------- training
    def configure_training(self, lm_training: str = "full", train_vision: bool = False) -> None:
        """Set requires_grad: compressor always, LM per `lm_training`, vision tower if asked, backbone never."""
        if lm_training not in LM_MODES:
            raise NavmemError(f"lm_training {lm_training!r} is not one of {LM_MODES}")
        if self._lora and lm_training != "lora":
            raise NavmemError("this navigator carries LoRA adapters; it can only train with lm_training='lora'")
        if lm_training == "lora" and not self._lora:
            self._inject_lora()
        self.config = replace(self.config, lm_training=lm_training, train_vision=train_vision)
        for p in self.parameters():
            p.requires_grad_(False)
        if self.compressor is not None:
            self.compressor.requires_grad_(True)
        lm = self.vlm.model.language_model
        if lm_training == "full":
            lm.requires_grad_(True)
            self.vlm.lm_head.requires_grad_(True)
        elif lm_training == "lora":
            for name, p in lm.named_parameters():
                p.requires_grad_("lora_" in name)
        if train_vision:
            visual = self.vlm.model.visual
            visual.blocks.requires_grad_(True)
            visual.merger.requires_grad_(True)
            if self.rate == 1:
                visual.patch_embed.requires_grad_(True)

    def _inject_lora(self) -> None:
        from peft import LoraConfig, inject_adapter_in_model

        c = self.config
        lora = LoraConfig(
            r=c.lora_rank, lora_alpha=c.lora_alpha, lora_dropout=c.lora_dropout, target_modules=list(c.lora_targets)
        )
        inject_adapter_in_model(lora, self.vlm.model.language_model)
        self._lora = True

    def fit_tokenizer(self, tokenizer: Any) -> None:
        """Check `tokenizer` speaks this model's image token; grow the embeddings if it has more ids."""
        image_id = tokenizer.convert_tokens_to_ids("<|image_pad|>")
        if image_id != self.image_token_id:
            raise NavmemError(f"tokenizer's <|image_pad|> is id {image_id}, the model expects {self.image_token_id}")
        vocab = int(self.vlm.config.text_config.vocab_size)
        if len(tokenizer) > vocab:
            self.vlm.resize_token_embeddings(len(tokenizer))

    # ------------------------------------------------------------------------------- geometry
    def tokens_per_frame(self, height: int, width: int) -> int:
        """Language-model tokens one frame of this size costs (equal to the forward's count)."""
        gh, gw = self._vision_grid(height, width)
        return (gh // self.merge_size) * (gw // self.merge_size)

    def _vision_grid(self, height: int, width: int) -> tuple[int, int]:
        vcfg = self.vlm.config.vision_config
        patch = self.backbone.patch_size if self.backbone is not None else 16
        return vision_grid(
            height, width, self.rate, patch, self.merge_size, int(vcfg.patch_size),
            self.config.min_pixels, self.config.max_pixels,
        )  # fmt: skip

    def _check_frames(self, frames: Tensor) -> None:
        if not isinstance(frames, Tensor) or frames.ndim != 4 or frames.shape[1] != 3:
            shape = tuple(frames.shape) if isinstance(frames, Tensor) else type(frames).__name__
            raise NavmemError(f"frames must be a float tensor (N, 3, H, W), got {shape}")
        if not frames.is_floating_point():
            raise NavmemError(f"frames must be float in [0, 1], got dtype {frames.dtype}")
        h, w = frames.shape[-2:]
        if self.config.frame_size is not None and (h, w) != self.config.frame_size:
            fh, fw = self.config.frame_size
            raise NavmemError(f"frames are {h}x{w} but this navigator takes {fh}x{fw} (H x W) frames")
        if self.backbone is not None and (h < self.backbone.patch_size or w < self.backbone.patch_size):
            raise NavmemError(f"frames {h}x{w} are smaller than one backbone patch ({self.backbone.patch_size} px)")
        if frames.numel() and (float(frames.min()) < -1e-3 or float(frames.max()) > 1.0 + 1e-3):
            raise NavmemError("frames must hold values in [0, 1] (divide uint8 images by 255)")

    # ------------------------------------------------------------------------------- vision
    def vision_grid_features(self, frames: Tensor) -> Tensor:
        """Frames → (N, C_vision, H, W): the grid entering Qwen's first vision block, raster layout."""
        self._check_frames(frames)
        visual = self.vlm.model.visual
        if self.rate == 1:
            vcfg = self.vlm.config.vision_config
            patches, (hp, wp) = qwen_pixel_patches(
                frames, self.config.qwen_image_mean, self.config.qwen_image_std, int(vcfg.patch_size),
                int(vcfg.temporal_patch_size), self.merge_size, self.config.min_pixels, self.config.max_pixels,
            )  # fmt: skip
            emb = visual.patch_embed(patches.to(visual.patch_embed.proj.weight.dtype))
            return emb.reshape(frames.shape[0], hp, wp, -1).permute(0, 3, 1, 2)
        assert self.backbone is not None and self.compressor is not None
        feats = self.backbone(frames).to(next(self.compressor.parameters()).dtype)
        return self.compressor(feats)

    def visual_tokens_from_grid(self, grid: Tensor) -> Tensor:
        """(N, C_vision, H, W) raster grid → (N, H·W/4, lm_hidden) via Qwen's stock blocks and merger."""
        n, _, h, w = grid.shape
        tokens = merge_order(grid, self.merge_size)
        merged = run_vision_tower(self.vlm.model.visual, tokens, (h, w))
        return merged.reshape(n, (h // self.merge_size) * (w // self.merge_size), -1)

    def visual_tokens(self, frames: Tensor) -> Tensor:
        """Frames (N, 3, H, W) float in [0, 1] → (N, T, lm_hidden), T = tokens_per_frame(H, W)."""
        return self.visual_tokens_from_grid(self.vision_grid_features(frames))

    # ------------------------------------------------------------------------------- prompt
    def segment_embeddings(
        self, input_ids: LongTensor, frames: Tensor | None, start_position: int
    ) -> tuple[Tensor, LongTensor, int]:
        """Embed one prompt segment at M-RoPE position `start_position`.

        Returns inputs_embeds (1, L, D), position_ids (3, 1, L) and the next free position.
        Image pad tokens are replaced by the frames' visual tokens, frame after frame.
        """
        ids = input_ids.reshape(-1)
        if frames is None:
            vis, grid = None, (0, 0)
        else:
            vis = self.visual_tokens(frames)
            grid = self._merged_grid(frames)
        return self._embed_row(ids, vis, grid, start_position)

    def _merged_grid(self, frames: Tensor) -> tuple[int, int]:
        gh, gw = self._vision_grid(int(frames.shape[-2]), int(frames.shape[-1]))
        return gh // self.merge_size, gw // self.merge_size

    def _embed_row(
        self, ids: Tensor, vis: Tensor | None, grid: tuple[int, int], start: int
    ) -> tuple[Tensor, LongTensor, int]:
        embeds = self.vlm.model.language_model.embed_tokens(ids)[None]
        is_image = ids == self.image_token_id
        runs = _runs(is_image)
        n_images = sum(1 for flag, _, _ in runs if flag)
        per_frame = grid[0] * grid[1]
        if vis is None and n_images:
            raise NavmemError(f"segment has {n_images} image placeholder runs but no frames")
        if vis is not None:
            bad = [b - a for flag, a, b in runs if flag and b - a != per_frame]
            if n_images != vis.shape[0] or bad:
                raise NavmemError(
                    f"segment holds {n_images} image runs (lengths {[b - a for f, a, b in runs if f]}) but "
                    f"{vis.shape[0]} frames of {per_frame} tokens each were given"
                )
            embeds = embeds.masked_scatter(is_image[None, :, None], vis.to(embeds.dtype).reshape(-1))
        pos = torch.empty(3, ids.numel(), dtype=torch.long, device=ids.device)
        cur = int(start)
        gh, gw = grid
        for flag, a, b in runs:
            if not flag:
                pos[:, a:b] = torch.arange(cur, cur + b - a, device=ids.device)
                cur += b - a
            else:
                rows = torch.arange(gh, device=ids.device).repeat_interleave(gw)
                cols = torch.arange(gw, device=ids.device).repeat(gh)
                pos[0, a:b] = cur
                pos[1, a:b] = cur + rows
                pos[2, a:b] = cur + cols
                cur += max(gh, gw)
        return embeds, pos[:, None, :], cur

    # ------------------------------------------------------------------------------- language model
    def lm_forward(
        self,
        inputs_embeds: Tensor,
        position_ids: LongTensor,
        past_key_values: Any = None,
        attention_mask: Tensor | None = None,
        labels: LongTensor | None = None,
        use_cache: bool = False,
    ) -> CausalLMOutputWithPast:
        """Qwen's language model + lm_head on embeddings; `.cache` holds the KV cache when use_cache."""
        out = self.vlm.model.language_model(
            inputs_embeds=inputs_embeds,
            position_ids=position_ids,
            attention_mask=attention_mask,
            cache=past_key_values,
            use_cache=use_cache,
        )
        logits = self.vlm.lm_head(out.last_hidden_state)
        loss = None
        if labels is not None:
            vocab = self.vlm.config.text_config.vocab_size
            loss = self.vlm.loss_function(logits=logits, labels=labels, vocab_size=vocab)
        return CausalLMOutputWithPast(loss=loss, logits=logits, cache=out.cache if use_cache else None)

    def forward(
        self,
        input_ids: LongTensor,
        frames: Tensor | None = None,
        labels: LongTensor | None = None,
        attention_mask: Tensor | None = None,
    ) -> CausalLMOutputWithPast:
        """Whole prompts (B, L); `frames` holds every image of the batch in order, all one size.

        Padded positions (attention_mask 0) are skipped when numbering positions, as Qwen does.
        """
        if input_ids.ndim == 1:
            input_ids = input_ids[None]
        vis, grid = (None, (0, 0)) if frames is None else (self.visual_tokens(frames), self._merged_grid(frames))
        rows_e, rows_p = [], []
        used = 0
        for b in range(input_ids.shape[0]):
            keep = attention_mask[b].bool() if attention_mask is not None else torch.ones_like(input_ids[b], dtype=torch.bool)
            ids = input_ids[b][keep]
            k = sum(1 for flag, _, _ in _runs(ids == self.image_token_id) if flag)
            row_vis = None if vis is None else vis[used : used + k]
            used += k
            e, p, _ = self._embed_row(ids, row_vis, grid, 0)
            full_e = self.vlm.model.language_model.embed_tokens(input_ids[b])[None]
            full_p = torch.ones(3, 1, input_ids.shape[1], dtype=torch.long, device=input_ids.device)
            full_e = full_e.masked_scatter(keep[None, :, None], e)
            full_p[:, :, keep] = p
            rows_e.append(full_e)
            rows_p.append(full_p)
        if vis is not None and used != vis.shape[0]:
            raise NavmemError(f"prompts hold {used} images but {vis.shape[0]} frames were given")
        return self.lm_forward(
            torch.cat(rows_e, 0), torch.cat(rows_p, 1), attention_mask=attention_mask, labels=labels
        )

    # ------------------------------------------------------------------------------- saving
    def save_pretrained(self, path: str | Path, processor: NavProcessor | None = None) -> None:
        """Write a checkpoint directory atomically: vlm/ (stock HF), backbone/, compressor, LoRA, json.

        An existing directory is replaced as a whole; pass `processor` to keep its tokenizer inside
        (`NavProcessor.from_pretrained(path)` reads it back).
        """
        path = Path(path)
        tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        vlm_state, lora_state = {}, {}
        for key, value in self.vlm.state_dict().items():
            if "lora_" in key:
                lora_state[key] = value.detach().contiguous()
            else:
                vlm_state[key.replace(".base_layer.", ".")] = value
        self.vlm.save_pretrained(str(tmp / "vlm"), state_dict=vlm_state)
        if lora_state:
            save_file(lora_state, str(tmp / "lora.safetensors"))
        if self.backbone is not None:
            self.backbone.save_pretrained(tmp / "backbone")
        if processor is not None:
            processor.save_pretrained(tmp)
        if self.compressor is not None:
            state = {k: v.detach().contiguous() for k, v in self.compressor.state_dict().items()}
            save_file(state, str(tmp / "compressor.safetensors"))
        meta = {"format_version": FORMAT_VERSION, **asdict(self.config)}
        meta["lora"] = self._lora
        (tmp / "navigator.json").write_text(json.dumps(meta, indent=2))  # written last: marks completeness
        old = path.parent / f".{path.name}.old-{os.getpid()}"
        if path.exists():
            path.rename(old)
        tmp.rename(path)
        if old.exists():
            shutil.rmtree(old)

    @classmethod
    def from_pretrained(
        cls, path_or_hub_id: str | Path, dtype: torch.dtype | None = None, rate: int | None = None
    ) -> QwenNavigator:
        """Load a navmem checkpoint; a stock Qwen2.5-VL path/hub id loads too, but only with `rate=1`."""
        path = Path(path_or_hub_id)
        meta_file = path / "navigator.json"
        if not meta_file.is_file():
            if rate == 1:
                return cls.from_base(path_or_hub_id, rate=1, dtype=dtype)
            raise NavmemError(
                f"{path_or_hub_id}: no navigator.json, so no compressor weights; pass rate=1 to use a stock "
                "Qwen2.5-VL checkpoint as is, or QwenNavigator.from_base(...) to start a new compressor"
            )
        meta = json.loads(meta_file.read_text())
        has_lora = bool(meta.pop("lora", False))
        config = NavigatorConfig.from_json(meta, str(meta_file))
        if rate is not None and rate != config.rate:
            raise NavmemError(f"{path}: checkpoint has rate {config.rate}, asked for rate {rate}")
        from transformers import Qwen2_5_VLForConditionalGeneration

        kwargs = {"dtype": dtype} if dtype is not None else {}
        vlm = Qwen2_5_VLForConditionalGeneration.from_pretrained(str(path / "vlm"), **kwargs)
        vlm.eval()
        backbone = compressor = None
        if config.rate != 1:
            comp_file = path / "compressor.safetensors"
            if not comp_file.is_file():
                raise NavmemError(f"{path}: rate {config.rate} checkpoint has no compressor weights ({comp_file.name})")
            backbone = FrozenBackbone.load_saved(path / "backbone", dtype)
            compressor = CompressionTokenizer(
                backbone.hidden_size, int(vlm.config.vision_config.hidden_size), config.rate, config.hidden_channels
            )
            _load_strict(compressor, load_file(str(comp_file)), comp_file)
            compressor.to(next(vlm.parameters()).dtype)
        nav = cls(vlm, backbone, compressor, replace(config, lm_training="frozen" if has_lora else config.lm_training))
        if has_lora:
            nav.configure_training("lora", config.train_vision)
            lora_file = path / "lora.safetensors"
            if not lora_file.is_file():
                raise NavmemError(f"{path}: navigator.json says LoRA but {lora_file.name} is missing")
            state = load_file(str(lora_file))
            missing = [k for k, _ in nav.vlm.named_parameters() if "lora_" in k and k not in state]
            if missing:
                raise NavmemError(f"{lora_file}: missing LoRA weights {missing[:3]}...")
            nav.vlm.load_state_dict(state, strict=False)
        return nav.eval()


def _runs(mask: Tensor) -> list[tuple[bool, int, int]]:
    """Maximal runs of equal values in a 1-D bool tensor: (value, start, end)."""
    n = int(mask.numel())
    if n == 0:
        return []
    change = torch.nonzero(mask[1:] != mask[:-1]).flatten().add(1).tolist()
    bounds = [0, *change, n]
    flags = mask[bounds[:-1]].tolist() if bounds[:-1] else []
    return [(bool(f), a, b) for f, a, b in zip(flags, bounds[:-1], bounds[1:])]


def _load_strict(module: nn.Module, state: dict[str, Tensor], source: Path) -> None:
    missing, unexpected = module.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise NavmemError(f"{source}: weights do not fit (missing {missing[:3]}, unexpected {unexpected[:3]})")


def _qwen_normalisation(source: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Qwen's image mean/std from its preprocessor config when reachable, else the CLIP defaults."""
    try:
        from transformers import AutoImageProcessor

        proc = AutoImageProcessor.from_pretrained(source)
        return tuple(proc.image_mean), tuple(proc.image_std)
    except (OSError, ValueError, ImportError, AttributeError, TypeError):
        return QWEN_IMAGE_MEAN, QWEN_IMAGE_STD
