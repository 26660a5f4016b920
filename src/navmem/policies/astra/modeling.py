"""The compressed-memory navigator: vision backbone → compression tokenizer → stock Qwen2.5-VL.

`QwenNavigator` is composed, not subclassed: `.vlm` is a stock `Qwen2_5_VLForConditionalGeneration`
whose vision blocks, 2×2 merger and language model are untouched; `.backbone` (DINOv3, frozen by
default, or another patch-grid ViT) and `.compressor` (`navmem.policies.compression.CompressionTokenizer`) replace
only Qwen's patch embedding. A compressed grid enters Qwen's first vision block in the merger-window
order the stock processor would have produced, with the grid's own `grid_thw`, so the vision blocks'
window attention, 2-D rotary positions and merger behave exactly as for a real image of that grid.
At rate 1 there is no backbone/compressor: raw pixels go through Qwen's own patch embedding.

The prompt is built in segments (system+instruction, one (pose, frame) per step, the question), and
`segment_embeddings` places any segment at an M-RoPE position, the way `get_rope_index` numbers it:
text advances one per token; an image of merged grid (h, w) starting at p gets (t, row, col) =
(p, p + i, p + j) and the next segment starts at p + max(h, w) (`navmem.policies.astra.positions`).
The streaming memory (`navmem.policies.astra.memory`) appends segments to a KV cache with
`lm_logits`, so only the tokens whose logits are wanted meet the vocabulary projection.

What trains (`configure_training`): the compressor always; the language model fully, via LoRA
(peft, injected in place) or not at all; Qwen's vision tower optionally; the backbone only when asked
(`train_backbone`: for a random backbone, never AstraNav-Memory's pretrained one).
`trainable_state()` is exactly that set (plus the compressor's BatchNorm statistics): what a
checkpoint holds (`navmem.policies.astra.checkpoint`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import torch
from torch import LongTensor, Tensor, nn
from transformers.modeling_outputs import CausalLMOutputWithPast

from navmem.errors import NavmemError
from navmem.policies.astra.configuration import POLICY_NAME, AstraConfig, LMTraining, parse_enum
from navmem.policies.astra.positions import image_runs, mrope_positions
from navmem.policies.astra.stock import load_stock_vlm, qwen_normalisation
from navmem.policies.astra.vision import (check_backbone_features, check_frames, merge_order, qwen_pixel_patches,
                                          run_vision_tower, vision_grid)
from navmem.policies.backbone import VisionBackbone
from navmem.policies.compression import CompressionTokenizer, seeded_compressor


class QwenNavigator(nn.Module):
    """Backbone + compression tokenizer + stock Qwen2.5-VL, with segment-wise prompt embedding."""

    policy_name = POLICY_NAME  # what a checkpoint records; the policy factory dispatches on it

    def __init__(
        self,
        vlm: nn.Module,
        backbone: VisionBackbone | None,
        compressor: CompressionTokenizer | None,
        config: AstraConfig,
        tokenizer: Any = None,
    ) -> None:
        """Compose already-built parts; most callers want `build`, `from_base` or a checkpoint loader."""
        super().__init__()
        rate = config.rate
        if (rate == 1) != (compressor is None) or (rate == 1) != (backbone is None):
            raise NavmemError(f"rate {rate} needs {'no' if rate == 1 else 'a'} backbone and compressor")
        if compressor is not None and compressor.rate != rate:
            raise NavmemError(f"the compressor compresses {compressor.rate}x but the config says rate {rate}")
        self.vlm = vlm
        self.backbone = backbone
        self.compressor = compressor
        self.config = config
        vcfg = vlm.config.vision_config
        self.merge_size: int = int(vcfg.spatial_merge_size)
        self.image_token_id: int = int(vlm.config.image_token_id)
        # The vocabulary of the stock weights; a tokenizer with more ids grows it (`fit_tokenizer`),
        # and a checkpoint then keeps the embeddings, which the stock weights cannot give back.
        self.base_vocab_size: int = int(vlm.config.get_text_config().vocab_size)
        if compressor is not None and compressor.out_channels != vcfg.hidden_size:
            raise NavmemError(
                f"compressor emits {compressor.out_channels} channels but Qwen's vision blocks take {vcfg.hidden_size}"
            )
        self._lora = False
        self.tokenizer: Any = None
        if tokenizer is not None:
            self.fit_tokenizer(tokenizer)
        self.configure_training(config.lm_training, config.train_vision)

    @property
    def rate(self) -> int:
        """The compression rate (read from the config, its one home)."""
        return self.config.rate

    # ------------------------------------------------------------------------------- building
    @classmethod
    def build(
        cls, vlm: nn.Module, backbone: VisionBackbone | None, config: AstraConfig, seed: int = 0, tokenizer: Any = None
    ) -> QwenNavigator:
        """A navigator around `vlm` with a freshly initialised compressor (weights from `seed`)."""
        compressor = None
        if config.rate != 1:
            if backbone is None:
                raise NavmemError(f"rate {config.rate} needs a backbone")
            compressor = seeded_compressor(
                backbone.hidden_size, int(vlm.config.vision_config.hidden_size), config.rate, config.hidden_channels,
                seed, merge_size=int(vlm.config.vision_config.spatial_merge_size),
            )  # fmt: skip
            compressor.to(next(vlm.parameters()).dtype)
        return cls(vlm, backbone, compressor, config, tokenizer)

    @classmethod
    def from_base(cls, config: AstraConfig, seed: int = 0, dtype: torch.dtype | None = None,
                  backbone: VisionBackbone | None = None) -> QwenNavigator:
        """Start training: the stock Qwen2.5-VL and backbone of `config.base` (paths or hub ids; `backbone` when
        already loaded from there), new compressor. Qwen's image mean/std are read from its preprocessor config."""
        vlm = load_stock_vlm(config.base.vlm, dtype)
        if backbone is None and config.rate != 1:
            backbone = VisionBackbone.from_pretrained(config.base.backbone, dtype=dtype)
        bb = backbone if config.rate != 1 else None
        mean, std = qwen_normalisation(config.base.vlm)
        return cls.build(vlm, bb, replace(config, qwen_image_mean=mean, qwen_image_std=std), seed=seed)

    @classmethod
    def from_random(
        cls, vlm_config: Any, backbone_config: Any, config: AstraConfig, tokenizer: Any = None,
        backbone: VisionBackbone | None = None,
    ) -> QwenNavigator:
        """Random stock parts from Hugging Face configs, seeded by `config.base.random_seed`.

        The vlm draws from the seed, the backbone from seed + 1, the compressor from seed + 2: the
        same numbers every time, which is what lets a checkpoint of a random base leave it out.
        A pretrained `backbone` given instead of `backbone_config` is used as it is.
        """
        from transformers import Qwen2_5_VLForConditionalGeneration

        seed = config.base.random_seed
        if seed is None:
            raise NavmemError("from_random needs config.base.random_seed")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            vlm = Qwen2_5_VLForConditionalGeneration(vlm_config)
        vlm.eval()
        if backbone is None and config.rate != 1:
            backbone = VisionBackbone.from_config(backbone_config, seed=seed + 1)
        return cls.build(vlm, backbone, config, seed=seed + 2, tokenizer=tokenizer)

    # ------------------------------------------------------------------------------- training
    def configure_training(self, lm_training: LMTraining | str = LMTraining.FULL, train_vision: bool = False,
                           train_backbone: bool = False) -> None:
        """Set requires_grad: compressor always, LM per `lm_training`, vision tower if asked, the backbone
        only if asked (AstraNav-Memory's is pretrained and frozen; a random tiny one frozen is noise)."""
        mode = parse_enum(LMTraining, lm_training, "lm_training")
        if self._lora and mode is not LMTraining.LORA:
            raise NavmemError("this navigator carries LoRA adapters; it can only train with lm_training='lora'")
        if mode is LMTraining.LORA and not self._lora:
            self._inject_lora()
        self.config = replace(self.config, lm_training=mode, train_vision=bool(train_vision))
        for p in self.parameters():
            p.requires_grad_(False)
        if self.compressor is not None:
            self.compressor.requires_grad_(True)
        lm = self.vlm.model.language_model
        if mode is LMTraining.FULL:
            lm.requires_grad_(True)
            self.vlm.lm_head.requires_grad_(True)
        elif mode is LMTraining.LORA:
            for name, p in lm.named_parameters():
                p.requires_grad_("lora_" in name)
        if self.backbone is not None:
            self.backbone.unfreeze() if train_backbone else self.backbone.freeze()
        if train_vision:
            visual = self.vlm.model.visual
            visual.blocks.requires_grad_(True)
            visual.merger.requires_grad_(True)
            if self.rate == 1:
                visual.patch_embed.requires_grad_(True)

    def trainable_state(self) -> dict[str, Tensor]:
        """The weights training changes: every trainable parameter, the compressor's buffers, and the
        embeddings when the vocabulary outgrew the stock one. What a checkpoint saves."""
        trainable = {n for n, p in self.named_parameters() if p.requires_grad}
        grown = int(self.vlm.config.get_text_config().vocab_size) != self.base_vocab_size
        state = {}
        for name, value in self.state_dict().items():
            if name in trainable or name.startswith("compressor.") or (
                grown and name.startswith(("vlm.model.language_model.embed_tokens.", "vlm.lm_head."))
            ):
                state[name] = value
        return state

    def _inject_lora(self) -> None:
        from peft import LoraConfig, inject_adapter_in_model

        c = self.config
        lora = LoraConfig(
            r=c.lora_rank, lora_alpha=c.lora_alpha, lora_dropout=c.lora_dropout, target_modules=list(c.lora_targets)
        )
        inject_adapter_in_model(lora, self.vlm.model.language_model)
        self._lora = True

    def fit_tokenizer(self, tokenizer: Any) -> None:
        """Adopt `tokenizer`: checked for Qwen's special tokens and this model's image id, given the
        `<coordinate>` tags when it lacks them; the embeddings grow if it then has more ids."""
        from navmem.policies.astra.processing import NavProcessor

        tokenizer = NavProcessor(tokenizer).tokenizer  # adds the tags first, so the growth covers them
        image_id = tokenizer.convert_tokens_to_ids("<|image_pad|>")
        if image_id != self.image_token_id:
            raise NavmemError(f"tokenizer's <|image_pad|> is id {image_id}, the model expects {self.image_token_id}")
        vocab = int(self.vlm.config.text_config.vocab_size)
        if len(tokenizer) > vocab:
            self.vlm.resize_token_embeddings(len(tokenizer))
        self.tokenizer = tokenizer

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

    # ------------------------------------------------------------------------------- vision
    def vision_grid_features(self, frames: Tensor | None = None, backbone_features: Tensor | None = None) -> Tensor:
        """Frames → (N, C_vision, H, W): the grid entering Qwen's first vision block, raster layout.

        `backbone_features` (N, C, Hp, Wp), the frozen backbone's output cached beforehand, stand in
        for `frames`: the backbone is skipped and the compressor takes them as they are.
        """
        if (frames is None) == (backbone_features is None):
            raise NavmemError("the navigator's vision takes frames or backbone_features (one of them)")
        if self.rate != 1:
            assert self.backbone is not None and self.compressor is not None
            if backbone_features is None:
                check_frames(frames, self.config.frame_size, self.backbone.patch_size)
                backbone_features = self.backbone(frames)
            else:
                check_backbone_features(backbone_features, self.config.frame_size, self.backbone.hidden_size,
                                        self.backbone.patch_size)
            return self.compressor(backbone_features.to(next(self.compressor.parameters()).dtype))
        if frames is None:
            raise NavmemError("rate 1 has no backbone: it takes frames, not backbone_features")
        check_frames(frames, self.config.frame_size, None)
        visual, vcfg = self.vlm.model.visual, self.vlm.config.vision_config
        patches, (hp, wp) = qwen_pixel_patches(
            frames, self.config.qwen_image_mean, self.config.qwen_image_std, int(vcfg.patch_size),
            int(vcfg.temporal_patch_size), self.merge_size, self.config.min_pixels, self.config.max_pixels,
        )  # fmt: skip
        emb = visual.patch_embed(patches.to(visual.patch_embed.proj.weight.dtype))
        return emb.reshape(frames.shape[0], hp, wp, -1).permute(0, 3, 1, 2)

    def visual_tokens_from_grid(self, grid: Tensor) -> Tensor:
        """(N, C_vision, H, W) raster grid → (N, H·W/4, lm_hidden) via Qwen's stock blocks and merger."""
        n, _, h, w = grid.shape
        tokens = merge_order(grid, self.merge_size)
        merged = run_vision_tower(self.vlm.model.visual, tokens, (h, w))
        return merged.reshape(n, (h // self.merge_size) * (w // self.merge_size), -1)

    def visual_tokens(self, frames: Tensor | None = None, backbone_features: Tensor | None = None) -> Tensor:
        """Frames (N, 3, H, W) float in [0, 1], or their `backbone_features` (N, C, Hp, Wp) → (N, T, lm_hidden),
        T = tokens_per_frame(H, W)."""
        return self.visual_tokens_from_grid(self.vision_grid_features(frames, backbone_features))

    # ------------------------------------------------------------------------------- prompt
    def segment_embeddings(
        self, input_ids: LongTensor, frames: Tensor | None, start_position: int,
        backbone_features: Tensor | None = None,
    ) -> tuple[Tensor, LongTensor, int]:
        """Embed one prompt segment at M-RoPE position `start_position`.

        Returns inputs_embeds (1, L, D), position_ids (3, 1, L) and the next free position.
        Image pad tokens are replaced by the frames' visual tokens (or their `backbone_features`'), frame
        after frame.
        """
        vis, grid = self._vision_input(frames, backbone_features)
        return self._embed_row(input_ids.reshape(-1), vis, grid, start_position)

    def _vision_input(self, frames: Tensor | None, backbone_features: Tensor | None) -> tuple[Tensor | None, tuple[int, int]]:
        """The visual tokens of frames or of their backbone features, and the merged grid (h, w) of one frame."""
        if frames is None and backbone_features is None:
            return None, (0, 0)
        vis = self.visual_tokens(frames, backbone_features)
        if backbone_features is None:
            h, w = frames.shape[-2:]  # type: ignore[union-attr]
        else:  # a frame of that many patches: the same grid
            h, w = (v * self.backbone.patch_size for v in backbone_features.shape[-2:])  # type: ignore[union-attr]
        gh, gw = self._vision_grid(int(h), int(w))
        return vis, (gh // self.merge_size, gw // self.merge_size)

    def _embed_row(
        self, ids: Tensor, vis: Tensor | None, grid: tuple[int, int], start: int
    ) -> tuple[Tensor, LongTensor, int]:
        embeds = self.vlm.model.language_model.embed_tokens(ids)[None]
        is_image = ids == self.image_token_id
        runs = image_runs(is_image)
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
        pos, cur = mrope_positions(runs, grid, start, ids.device)
        return embeds, pos[:, None, :], cur

    # ------------------------------------------------------------------------------- language model
    @property
    def placeholder_token_ids(self) -> tuple[int, ...]:
        """Visual placeholder ids (image, video, vision start): an answer never contains them."""
        config = self.vlm.config
        names = ("image_token_id", "video_token_id", "vision_start_token_id")
        return tuple(int(getattr(config, n)) for n in names if getattr(config, n, None) is not None)

    @property
    def lm_layers(self) -> tuple[int, tuple[str, ...]]:
        """(number of language-model layers, their attention kinds): the shape of a KV cache for it."""
        text = self.vlm.config.get_text_config()
        return int(text.num_hidden_layers), tuple(sorted(set(getattr(text, "layer_types", None) or ("full_attention",))))

    def lm_logits(
        self, inputs_embeds: Tensor, position_ids: LongTensor, cache: Any = None, attention_mask: Any = None,
        keep: int = 1,
    ) -> Tensor:
        """Logits ``(keep, V)`` of the last `keep` tokens of one row, extending `cache` when given.

        Only those tokens meet the vocabulary projection (at 500 frames × 151k tokens projecting the
        whole context would alone cost gigabytes): the streaming memory's one entry into the model.
        """
        out = self.vlm.model.language_model(
            inputs_embeds=inputs_embeds, position_ids=position_ids, attention_mask=attention_mask,
            cache=cache, use_cache=cache is not None,
        )  # fmt: skip
        return self.vlm.lm_head(out.last_hidden_state[0, -keep:])

    def lm_forward(
        self,
        inputs_embeds: Tensor,
        position_ids: LongTensor,
        attention_mask: Tensor | None = None,
        labels: LongTensor | None = None,
    ) -> CausalLMOutputWithPast:
        """Qwen's language model + lm_head on whole embedded prompts; the loss when `labels` are given."""
        out = self.vlm.model.language_model(
            inputs_embeds=inputs_embeds, position_ids=position_ids, attention_mask=attention_mask, use_cache=False
        )
        logits = self.vlm.lm_head(out.last_hidden_state)
        loss = None
        if labels is not None:
            vocab = self.vlm.config.get_text_config().vocab_size
            loss = self.vlm.loss_function(logits=logits, labels=labels, vocab_size=vocab)
        return CausalLMOutputWithPast(loss=loss, logits=logits)

    def forward(
        self,
        input_ids: LongTensor,
        frames: Tensor | None = None,
        labels: LongTensor | None = None,
        attention_mask: Tensor | None = None,
        frame_index: LongTensor | None = None,
        backbone_features: Tensor | None = None,
    ) -> CausalLMOutputWithPast:
        """Whole prompts (B, L); `frames` holds every image of the batch in order, all one size.

        With `frame_index`, `frames` holds each distinct frame once and the prompts' images are
        `frames[frame_index]` in order (each frame is encoded once however many prompts show it).
        `backbone_features` (the backbone's output for those frames, cached) may stand in for `frames`.
        Padded positions (attention_mask 0) are skipped when numbering positions, as Qwen does.
        """
        if input_ids.ndim == 1:
            input_ids = input_ids[None]
        vis, grid = self._vision_input(frames, backbone_features)
        if vis is not None and frame_index is not None:
            vis = vis[frame_index]
        rows_e, rows_p = [], []
        used = 0
        for b in range(input_ids.shape[0]):
            keep = attention_mask[b].bool() if attention_mask is not None else torch.ones_like(input_ids[b], dtype=torch.bool)
            ids = input_ids[b][keep]
            k = sum(1 for flag, _, _ in image_runs(ids == self.image_token_id) if flag)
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
