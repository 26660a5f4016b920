"""The hierarchical-memory policy: stock LLaVA-OneVision with its own memory injected via `inputs_embeds`.

Composition, not subclassing: `HierMemPolicy` holds a stock `LlavaOnevisionForConditionalGeneration`
(SigLIP tower, GELU projector, Qwen2) and adds only Move-to-Anything's parts (§4.1–4.2):

* `slot_mlp` — the long-term aggregator: slot = m + MLP(m), m the mean of a group's per-frame
  features. The skip and the zero-initialised last layer make a fresh slot equal the mean, which is
  already in the language model's embedding space (the projector put it there), so a pretrained LM is
  not fed noise at the start of fine-tuning;
* `time_embedding` (E_time) and `segment_embedding` (E_seg), zero-initialised for the same reason,
  each present only when switched on.

Short-term frames go through the tower, the projector and the stock 2×2 pooling exactly as
LLaVA-OneVision's video path does (`encode_frames`), so with W covering every frame and both
embeddings off the logits equal stock LLaVA-OneVision's own forward. The answer is read from four
rows of the LM head at the prompt's last position (`action_logits`): nothing is generated or parsed.

Each distinct frame of a batch goes through the vision tower once (the collator deduplicates them,
`frame_index` says which frames a sample has), since the tower dominates CPU cost. A frozen tower's
output can be computed once per frame and cached (`tower_features`): a batch that carries
`vision_features` instead of `pixel_values` skips the tower and gives the same logits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navmem.errors import NavmemError
from navmem.policies.hiermem.aux_losses import semantic_loss, target_loss
from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.layout import HistoryLayout, pooled_side
from navmem.policies.hiermem.parts import SemanticHead, SlotMLP, class_name_ids, zero_embedding

SHORT_TERM, LONG_TERM = 0, 1  # segment ids
PART_NAMES = ("vision_tower", "projector", "language_model", "memory")


class HierMemPolicy(nn.Module):
    """LLaVA-OneVision + short/long-term memory + temporal/segment embeddings → four action logits."""

    def __init__(self, llava: nn.Module, config: HierMemConfig, processor: Any, seed: int = 0) -> None:
        """`llava` a stock LlavaOnevisionForConditionalGeneration; `processor` a HierMemProcessor for it.

        The added modules' random init depends only on `seed`.
        """
        super().__init__()
        self.llava = llava
        self.config = config
        self.processor = processor
        text = llava.config.text_config
        dim = int(text.hidden_size)
        self.hidden_size = dim
        self.grid_side = pooled_side(processor.image_size, processor.patch_size)
        if config.slot_grid > self.grid_side:
            raise NavmemError(
                f"hiermem config: slot_grid {config.slot_grid} exceeds a frame's token grid side {self.grid_side}"
            )
        dtype = llava.get_input_embeddings().weight.dtype
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.slot_mlp = SlotMLP(dim).to(dtype) if config.aggregator == "mean_mlp" and config.num_slots else None
            time_rows = config.time_table_size
            self.time_embedding = zero_embedding(time_rows, dim, dtype) if config.temporal_embedding else None
            self.segment_embedding = zero_embedding(2, dim, dtype) if config.segment_embedding else None
            bins = config.aux_target_bins
            self.target_head = nn.Linear(dim, bins + 1).to(dtype) if bins else None
            self.semantic_head = None
            if config.aux_semantic_weight > 0:
                names = class_name_ids(processor.tokenizer) if config.aux_semantic_tied else None
                self.semantic_head = SemanticHead(dim, config.semantic_classes, names).to(dtype)
        self.register_buffer("action_ids", torch.tensor(processor.action_token_ids, dtype=torch.long), persistent=False)
        self._slot_mlp_used = False
        self.apply_trainable()

    # ---- parts and parameters ------------------------------------------------------------------
    def parts(self) -> dict[str, list[nn.Module | nn.Parameter]]:
        """The four parameter groups by name (PART_NAMES): what is frozen or trained together."""
        inner = self.llava.model
        # the modules Move-to-Anything adds to LLaVA-OneVision (and the training-only auxiliary head)
        added = (self.slot_mlp, self.time_embedding, self.segment_embedding, self.target_head, self.semantic_head)
        memory = [m for m in added if m is not None]
        return {
            "vision_tower": [inner.vision_tower],
            "projector": [inner.multi_modal_projector, inner.image_newline],
            "language_model": [inner.language_model, self.llava.lm_head],
            "memory": memory,
        }

    def apply_trainable(self) -> None:
        """Freeze or unfreeze each part as the config says (the memory modules are always trained)."""
        c = self.config
        flags = {"vision_tower": c.train_vision_tower, "projector": c.train_projector,
                 "language_model": c.train_language_model, "memory": True}  # fmt: skip
        for name, items in self.parts().items():
            for p in _params(items):
                p.requires_grad_(flags[name])

    def parameter_groups(self, lr: float, lrs: Mapping[str, float] | None = None) -> list[dict[str, Any]]:
        """Optimiser groups of the parameters that train now, one per part, each with its learning rate.

        `lrs` may give a part (PART_NAMES) its own rate. Frozen parameters are in no group; a
        parameter shared by two parts (tied embeddings) is in the first only.
        """
        lrs = dict(lrs or {})
        unknown = sorted(set(lrs) - set(PART_NAMES))
        if unknown:
            raise NavmemError(f"parameter_groups: unknown part {unknown[0]!r}; parts are {', '.join(PART_NAMES)}")
        seen: set[int] = set()
        groups = []
        for name, items in self.parts().items():
            params = []
            for p in _params(items):
                if p.requires_grad and id(p) not in seen:
                    seen.add(id(p))
                    params.append(p)
            if params:
                groups.append({"name": name, "params": params, "lr": float(lrs.get(name, lr))})
        return groups

    def trainable_state_dict(self) -> dict[str, Tensor]:
        """Name → tensor of every parameter that trains (what a training checkpoint stores)."""
        return {n: p.detach() for n, p in self.named_parameters() if p.requires_grad}

    def load_trainable_state_dict(self, state: Mapping[str, Tensor]) -> None:
        """Load `trainable_state_dict()` output; NavmemError naming a missing, unexpected or misshapen key."""
        own = dict(self.named_parameters())
        expected = {n for n, p in own.items() if p.requires_grad}
        missing, extra = sorted(expected - set(state)), sorted(set(state) - expected)
        if missing or extra:
            what = f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}"
            raise NavmemError(f"trainable weights do not match this policy: {what}")
        with torch.no_grad():
            for name in expected:
                value = state[name]
                if tuple(value.shape) != tuple(own[name].shape):
                    want = tuple(own[name].shape)
                    raise NavmemError(f"trainable weight {name!r}: shape {tuple(value.shape)}, expected {want}")
                own[name].copy_(value)

    def gradient_checkpointing_enable(self) -> None:
        """Recompute the LM's (and tower's) activations in the backward pass to save memory."""
        self.llava.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})

    # ---- visual features -----------------------------------------------------------------------
    def tower_features(self, pixel_values: Tensor) -> Tensor:
        """(N, 3, S, S) normalised frames → (N, patches, C): the tower's hidden state LLaVA-OneVision selects.

        What a feature cache stores for a frozen tower (`vision_feature_layer`, and the CLS dropped
        under the "default" strategy). No graph unless the tower trains.
        """
        inner = self.llava.model
        cfg = self.llava.config
        dtype = self.llava.get_input_embeddings().weight.dtype
        pixel_values = pixel_values.to(device=self.action_ids.device, dtype=dtype)
        tower_trains = any(p.requires_grad for p in inner.vision_tower.parameters())
        # a frozen tower needs no graph: its activations are the largest of the model
        with torch.set_grad_enabled(torch.is_grad_enabled() and tower_trains):
            out = inner.vision_tower(pixel_values, output_hidden_states=True, return_dict=True)
            layer = cfg.vision_feature_layer
            if isinstance(layer, int):
                hidden = out.hidden_states[layer]
            else:
                hidden = torch.cat([out.hidden_states[i] for i in layer], dim=-1)
            if cfg.vision_feature_select_strategy == "default":
                hidden = hidden[:, 1:]
        return hidden

    def project_features(self, hidden: Tensor) -> Tensor:
        """(N, patches, C) tower features → (N, tokens_per_frame, D): the projector, then the stock 2×2 pooling."""
        inner = self.llava.model
        dtype = self.llava.get_input_embeddings().weight.dtype
        hidden = hidden.to(device=self.action_ids.device, dtype=dtype)
        return inner.apply_pooling(inner.multi_modal_projector(hidden))

    def encode_frames(self, pixel_values: Tensor) -> Tensor:
        """(N, 3, S, S) normalised frames → (N, tokens_per_frame, D): tower, projector, stock 2×2 pooling."""
        return self.project_features(self.tower_features(pixel_values))

    def batch_features(self, batch: Mapping[str, Any]) -> Tensor:
        """The batch's per-frame tokens: from cached `vision_features` (U, patches, C) when it carries
        them — the frozen tower's output, so the tower is skipped — else from `pixel_values`."""
        cached = batch.get("vision_features")
        if cached is not None:
            return self.project_features(cached)
        return self.encode_frames(batch["pixel_values"])

    def pool_frames(self, features: Tensor) -> Tensor:
        """(N, tokens_per_frame, D) → (N, slot_grid², D): each frame pooled to its long-term feature."""
        return self._pool_grid(features, self.config.slot_grid)

    def _pool_grid(self, features: Tensor, g: int) -> Tensor:
        """(N, tokens_per_frame, D) → (N, g², D): each frame's token grid average-pooled to g × g."""
        n, _, dim = features.shape
        side = self.grid_side
        if g == side:
            return features
        grid = features.reshape(n, side, side, dim).permute(0, 3, 1, 2)
        return F.adaptive_avg_pool2d(grid, g).permute(0, 2, 3, 1).reshape(n, g * g, dim)

    def make_slots(self, pooled: Tensor, groups: Sequence[tuple[int, int]]) -> Tensor:
        """(n, g², D) per-frame features of the older frames → (len(groups), g², D) slots."""
        if not groups:
            return pooled.new_zeros((0, *pooled.shape[1:]))
        if self.config.aggregator == "none":
            # the "N/A" ablation: no mean, no MLP; each group is represented by its newest frame as is
            return torch.stack([pooled[end - 1] for _, end in groups])
        means = torch.stack([pooled[start:end].mean(dim=0) for start, end in groups])
        assert self.slot_mlp is not None
        self._slot_mlp_used = True
        return self.slot_mlp(means)

    def visual_tokens(self, short: Tensor, slots: Tensor) -> tuple[Tensor, Tensor]:
        """Short-term frame features (n_st, S', D), slots (K, g², D) → the `<image>` and `<history>` runs.

        Pools the frames before the current one to `history_grid`² tokens (when set), adds E_time /
        E_seg (see the configuration's doc for t and s) and the stock newline after the short-term frames.
        """
        n_st = short.shape[0]
        parts = [short]
        if self.processor.history_side < self.grid_side and n_st > 1:
            parts = [self._pool_grid(short[:-1], self.processor.history_side), short[-1:]]
        runs, age = [], n_st - 1
        for frames in parts:
            runs.append(self._with_short_embeddings(frames, first_age=age).reshape(-1, short.shape[-1]))
            age -= frames.shape[0]
        return self._short_and_long(runs, slots)

    def _with_short_embeddings(self, frames: Tensor, first_age: int) -> Tensor:
        """Short-term frames (n, tokens, D) of ages first_age, first_age - 1, ... with E_time and E_seg added."""
        if self.time_embedding is not None:
            ages = torch.arange(first_age, first_age - frames.shape[0], -1, device=frames.device)
            frames = frames + self.time_embedding(ages)[:, None, :]
        if self.segment_embedding is not None:
            frames = frames + self.segment_embedding.weight[SHORT_TERM]
        return frames

    def _short_and_long(self, runs: list[Tensor], slots: Tensor) -> tuple[Tensor, Tensor]:
        """The `<image>` run (the short-term tokens, then the newline) and the `<history>` run (slots with
        their E_time / E_seg)."""
        k = slots.shape[0]
        if k and self.time_embedding is not None:
            # slot j from the newest is row W + 1 + j
            rows = self.config.window + 1 + torch.arange(k - 1, -1, -1, device=slots.device)
            slots = slots + self.time_embedding(rows)[:, None, :]
        if self.segment_embedding is not None:
            slots = slots + self.segment_embedding.weight[LONG_TERM]
        newline = self.llava.model.image_newline.to(runs[0].dtype)[None]
        return torch.cat([*runs, newline]), slots.reshape(-1, slots.shape[-1])

    def sample_tokens(
        self, features: Tensor, pooled: Tensor | None, index: Tensor, layout: HistoryLayout
    ) -> tuple[Tensor, Tensor]:
        """One sample's `<image>` and `<history>` runs from the batch's per-frame features."""
        short = features[index[layout.older_frames :]]
        if layout.groups:
            assert pooled is not None
            slots = self.make_slots(pooled[index[: layout.older_frames]], layout.groups)
        else:
            slots = features.new_zeros((0, self.config.slot_tokens, features.shape[-1]))
        return self.visual_tokens(short, slots)

    # ---- forward -------------------------------------------------------------------------------
    def embed(self, batch: Mapping[str, Any]) -> Tensor:
        """`inputs_embeds` (B, L, D): text embeddings with the memory's tokens at their placeholders."""
        return self._embed(batch)[0]

    def _embed(self, batch: Mapping[str, Any]) -> tuple[Tensor, Tensor]:
        """`embed`'s result and the batch's per-frame token features (U, S', D) it was built from."""
        ids = batch["input_ids"].to(self.action_ids.device)
        frame_index = batch["frame_index"]
        if len(frame_index) != ids.shape[0]:
            raise NavmemError(f"batch: {len(frame_index)} frame_index rows for {ids.shape[0]} input rows")
        text = self.llava.get_input_embeddings()(ids)
        features = self.batch_features(batch)
        layouts = [self.processor.layout(len(ix)) for ix in frame_index]
        pooled = self.pool_frames(features) if any(lay.groups for lay in layouts) else None
        st_id, lt_id = self.processor.short_term_token_id, self.processor.long_term_token_id
        rows = []
        for b, (index, layout) in enumerate(zip(frame_index, layouts)):
            short, long = self.sample_tokens(features, pooled, index.to(ids.device), layout)
            row = text[b]
            for token_id, values, what in ((st_id, short, "short-term"), (lt_id, long, "long-term")):
                positions = (ids[b] == token_id).nonzero(as_tuple=True)[0]
                if positions.numel() != values.shape[0]:
                    raise NavmemError(
                        f"batch row {b}: {positions.numel()} {what} placeholders for {values.shape[0]} tokens"
                    )
                if values.shape[0]:
                    row = row.index_put((positions,), values.to(row.dtype))
            rows.append(row)
        return torch.stack(rows), features

    def _hidden(self, batch: Mapping[str, Any]) -> Tensor:
        return self._hidden_and_features(batch)[0]

    def _hidden_and_features(self, batch: Mapping[str, Any]) -> tuple[Tensor, Tensor]:
        embeds, features = self._embed(batch)
        mask = batch.get("attention_mask")
        out = self.llava.model.language_model(
            inputs_embeds=embeds, attention_mask=None if mask is None else mask.to(embeds.device), use_cache=False
        )
        return out.last_hidden_state, features

    def last_hidden(self, batch: Mapping[str, Any]) -> Tensor:
        """(B, D) the LM's last hidden state at each row's last prompt token (where the answer is read)."""
        return self._last_hidden_and_features(batch)[0]

    def _last_hidden_and_features(self, batch: Mapping[str, Any]) -> tuple[Tensor, Tensor]:
        hidden, features = self._hidden_and_features(batch)
        last = batch["last_index"].to(hidden.device)
        return hidden[torch.arange(hidden.shape[0], device=hidden.device), last], features

    def action_head(self, hidden: Tensor) -> Tensor:
        """Hidden states (..., D) → the four action logits (..., 4), rows of the LM head."""
        head = self.llava.lm_head
        logits = hidden @ head.weight[self.action_ids].T
        if head.bias is not None:
            logits = logits + head.bias[self.action_ids]
        return logits

    def action_logits(self, batch: Mapping[str, Any]) -> Tensor:
        """(B, 4) logits of the actions, in `Action` order, at each row's last prompt token."""
        return self.action_head(self.last_hidden(batch))

    def sequence_logits(self, batch: Mapping[str, Any]) -> Tensor:
        """(B, L, vocab) logits over the whole prompt (what the parity test compares with stock)."""
        return self.llava.lm_head(self._hidden(batch))

    def forward(self, batch: Mapping[str, Any], loss: bool = False) -> Tensor:
        """`action_logits(batch)`, or with `loss=True` `loss(batch)`.

        A DDP wrapper only synchronises gradients of work done through its forward, so a training
        loop under accelerate calls `model(batch, loss=True)` rather than `model.module.loss(batch)`.
        """
        return self.loss(batch) if loss else self.action_logits(batch)

    def loss(self, batch: Mapping[str, Any]) -> Tensor:
        """Cross-entropy over the four action logits, weighted per sample (`weights`, e.g. inflection).

        The normalisation is VLN-CE's (`navmem.policies.action_loss.weighted_action_loss`): per
        episode sum w·l / sum w, then the mean over episodes, when the batch has `episode_ids`;
        otherwise the batch is one group.
        """
        from navmem.policies.action_loss import weighted_action_loss

        if "actions" not in batch:
            raise NavmemError("batch has no 'actions': the samples need an 'action' label to compute a loss")
        self._slot_mlp_used = False
        hidden, features = self._last_hidden_and_features(batch)
        logits = self.action_head(hidden).float()
        labels = batch["actions"].to(logits.device)
        weights = batch.get("weights")
        weights = None if weights is None else weights.to(logits.device, torch.float32)
        loss = weighted_action_loss(logits, labels, weights, batch.get("episode_ids"))
        if self.target_head is not None and torch.is_grad_enabled():
            loss = loss + self.config.aux_weight * self.target_loss(hidden, batch)
        if self.semantic_head is not None and torch.is_grad_enabled():
            loss = loss + self.config.aux_semantic_weight * self.semantic_loss(features, batch)
        if self.slot_mlp is not None and not self._slot_mlp_used and torch.is_grad_enabled():
            # a batch of short histories leaves the aggregator unused; a zero-valued term keeps its
            # gradients defined so DDP's all-reduce sees every parameter every step
            loss = loss + 0.0 * sum(p.sum() for p in self.slot_mlp.parameters() if p.requires_grad)
        return loss

    def target_loss(self, hidden: Tensor, batch: Mapping[str, Any]) -> Tensor:
        """The auxiliary target head's loss (`aux_losses.target_loss`)."""
        assert self.target_head is not None
        return target_loss(self.target_head, hidden, batch)

    def semantic_loss(self, features: Tensor, batch: Mapping[str, Any]) -> Tensor:
        """The dense semantic head's loss on each sample's current-frame tokens (`aux_losses.semantic_loss`)."""
        assert self.semantic_head is not None
        return semantic_loss(self.semantic_head, self.llava.get_input_embeddings(), features, batch)

    def predict(self, batch: Mapping[str, Any]) -> Tensor:
        """(B,) argmax actions as `Action` values."""
        with torch.no_grad():
            return self.action_logits(batch).argmax(dim=-1)


def _params(items: Sequence[nn.Module | nn.Parameter]) -> list[nn.Parameter]:
    out: list[nn.Parameter] = []
    for item in items:
        if isinstance(item, nn.Parameter):
            out.append(item)
        else:
            out.extend(item.parameters())
    return out
