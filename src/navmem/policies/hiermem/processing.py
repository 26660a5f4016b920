"""Prompt, tokenisation, frame preprocessing and the batch collator of the hierarchical-memory policy.

The prompt (Qwen2's chat layout, as LLaVA-OneVision uses it)::

    <|im_start|>system\\n{system}<|im_end|>\\n<|im_start|>user\\n{task}{instruction}\\n
    History: <history>\\nNow: <image>\\n{question}<|im_end|>\\n<|im_start|>assistant\\n

`<history>` becomes the long-term slots' tokens and `<image>` the short-term frames' tokens (then
LLaVA-OneVision's newline token). They are placeholders of the template, split off before
tokenising, and the instruction is tokenised with special tokens as plain text, so an instruction can
never forge a placeholder or end the turn. In the ids, short-term positions hold the
config's `video_token_id` (the short-term path is LLaVA-OneVision's video path: projector + 2×2
pooling + newline), long-term positions its `image_token_id`; the model overwrites both with
features, so with no long-term slots the ids are exactly what stock LLaVA-OneVision reads for a video.
The text before `<history>` depends only on the instruction: the streaming state caches its keys
and values once per instruction.

The collator takes model-agnostic samples — `frames` (a list of uint8 H×W×3 arrays, oldest first,
the current one last; or a (T, 3, H, W) float tensor in [0, 1] as `navmem.data.loaders.action.ActionDataset`
gives), `instruction`, `action` (an `Action`, its int or its name) and optionally `weight` — and
encodes each distinct frame once per batch: samples of one episode share most of their frames, so
frames are deduplicated (by `frame_ids` where the samples carry them, else by content hash) and every
sample refers to them by index.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from navmem.errors import NavmemError
from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.layout import HistoryLayout, history_layout, pooled_side, tokens_per_frame
from navmem.sim.semantic_labels import pool_category_grid

PROMPT_TEMPLATE = (
    "<|im_start|>system\n{system}<|im_end|>\n<|im_start|>user\n{task}{instruction}\n"
    "History: <history>\nNow: <image>\n{question}<|im_end|>\n<|im_start|>assistant\n"
)
HISTORY_PLACEHOLDER = "<history>"
IMAGE_PLACEHOLDER = "<image>"


def _split_template() -> tuple[str, str, str]:
    head, rest = PROMPT_TEMPLATE.split(HISTORY_PLACEHOLDER)
    middle, tail = rest.split(IMAGE_PLACEHOLDER)
    return head, middle, tail


class HierMemProcessor:
    """Tokenizer + memory settings + the LLaVA-OneVision token ids: prompts, frames and batches."""

    def __init__(self, tokenizer: Any, config: HierMemConfig, llava_config: Any) -> None:
        """Checks that every action word is one token and that the placeholder ids are in the vocabulary."""
        self.tokenizer = tokenizer
        self.config = config
        vision = llava_config.vision_config
        self.image_size = int(vision.image_size)
        self.patch_size = int(vision.patch_size)
        if config.frame_size != self.image_size:
            raise NavmemError(
                f"hiermem config: frame_size {config.frame_size} must equal the vision tower's "
                f"image_size {self.image_size}"
            )
        self.tokens_per_frame = tokens_per_frame(self.image_size, self.patch_size)
        # the earlier short-term frames' tokens: pooled to history_grid² (0, or a grid as large as the frame's
        # own: as many as the current frame's)
        side = pooled_side(self.image_size, self.patch_size)
        self.history_side = min(config.history_grid, side) if config.history_grid else side
        self.history_tokens = self.history_side ** 2
        self.short_term_token_id = int(llava_config.video_token_id)
        self.long_term_token_id = int(llava_config.image_token_id)
        vocab = int(llava_config.text_config.vocab_size)
        for name, tid in (("video_token_id", self.short_term_token_id), ("image_token_id", self.long_term_token_id)):
            if not 0 <= tid < vocab:
                raise NavmemError(f"llava config: {name} {tid} is outside the vocabulary of {vocab}")
        pad = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id
        if pad is None:
            raise NavmemError("hiermem tokenizer: it has neither a pad nor an eos token")
        self.pad_token_id = int(pad)
        ids = []
        for word in config.action_words:
            enc = tokenizer(word, add_special_tokens=False)["input_ids"]
            if len(enc) != 1:
                raise NavmemError(f"hiermem tokenizer: action word {word!r} is {len(enc)} tokens, must be exactly 1")
            ids.append(int(enc[0]))
        self.action_token_ids = tuple(ids)
        self._pieces_cache: dict[str, tuple[list[int], list[int], list[int]]] = {}

    # ---- prompt --------------------------------------------------------------------------------
    def _encode(self, text: str) -> list[int]:
        return list(self.tokenizer(text, add_special_tokens=False)["input_ids"])

    def prompt_pieces(self, instruction: str) -> tuple[list[int], list[int], list[int]]:
        """Token ids of the text before `<history>`, between the placeholders, and after `<image>`."""
        if not isinstance(instruction, str):
            raise NavmemError(f"instruction must be a string, got {type(instruction).__name__}")
        cached = self._pieces_cache.get(instruction)
        if cached is None:
            head, middle, tail = _split_template()
            c = self.config
            fill = {"system": c.system_prompt, "task": c.task_text, "question": c.question_text}
            before, after = head.split("{instruction}")
            # the instruction is text: a special token typed in it ("<image>", "<|im_end|>") stays text
            said = list(self.tokenizer(instruction, add_special_tokens=False, split_special_tokens=True)["input_ids"])
            prefix = self._encode(before.format(**fill)) + said + self._encode(after.format(**fill))
            cached = (prefix, self._encode(middle), self._encode(tail.format(**fill)))
            if len(self._pieces_cache) > 256:
                self._pieces_cache.clear()
            self._pieces_cache[instruction] = cached
        return cached[0], cached[1], cached[2]

    def layout(self, frames: int) -> HistoryLayout:
        """The layout of a `frames`-long history under this config."""
        c = self.config
        return history_layout(frames, c.window, c.num_slots, self.tokens_per_frame, c.slot_tokens,
                              self.history_tokens)

    def input_ids(self, instruction: str, layout: HistoryLayout) -> list[int]:
        """The whole prompt with `layout`'s placeholder runs."""
        prefix, middle, suffix = self.prompt_pieces(instruction)
        return (prefix + [self.long_term_token_id] * layout.long_tokens + middle
                + [self.short_term_token_id] * layout.short_tokens + suffix)  # fmt: skip

    # ---- frames --------------------------------------------------------------------------------
    def preprocess(self, frames: Sequence[Any] | Tensor) -> Tensor:
        """Frames (uint8 H×W×3 arrays, or float (3, H, W) in [0, 1]) → normalised (N, 3, S, S) float32."""
        tensors = [self._to_float(f, i) for i, f in enumerate(frames)]
        if not tensors:
            return torch.zeros((0, 3, self.image_size, self.image_size))
        out = []
        for t in tensors:
            if t.shape[-2:] != (self.image_size, self.image_size):
                t = F.interpolate(t[None], size=(self.image_size, self.image_size), mode="bilinear",
                                  align_corners=False, antialias=True)[0]  # fmt: skip
            out.append(t)
        # the tower's own normalisation (HierMemConfig: SigLIP's 0.5 / 0.5 unless a pretrained tower says otherwise)
        mean = torch.tensor(self.config.image_mean).view(1, 3, 1, 1)
        std = torch.tensor(self.config.image_std).view(1, 3, 1, 1)
        return (torch.stack(out) - mean) / std

    @staticmethod
    def _to_float(frame: Any, index: int) -> Tensor:
        if isinstance(frame, np.ndarray):
            if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
                raise NavmemError(f"frame {index}: expected a uint8 H×W×3 array, got {frame.dtype} {frame.shape}")
            return torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1).float() / 255.0
        if isinstance(frame, Tensor):
            if frame.ndim != 3 or frame.shape[0] != 3:
                raise NavmemError(f"frame {index}: expected a (3, H, W) tensor, got {tuple(frame.shape)}")
            return frame.float() / 255.0 if frame.dtype == torch.uint8 else frame.float()
        raise NavmemError(f"frame {index}: expected a uint8 array or a tensor, got {type(frame).__name__}")

    # ---- batches -------------------------------------------------------------------------------
    def collate(self, samples: Sequence[Mapping[str, Any]], features: Any = None) -> dict[str, Any]:
        """Samples → batch: distinct frames once, right-padded ids, per-sample frame indices, labels.

        Keys: `pixel_values` (U, 3, S, S), `input_ids` / `attention_mask` (B, L), `last_index` (B,),
        `frame_index` (B tensors of indices into `pixel_values`, oldest first), `weights` (B,) (1 where
        a sample has none), and when every sample has one, `actions` (B,) and `episode_ids`. Frames
        dedup by a sample's `frame_ids` ((episode_id, index) pairs) when it has them, else by content.

        With `features` (a frozen tower's `navmem.policies.feature_cache.FeatureCache`), the batch
        carries `vision_features` (U, patches, C) looked up by frame id instead of `pixel_values`, and
        every sample must have `frame_ids`.
        """
        from navmem.sim.base import Action

        if not samples:
            raise NavmemError("cannot collate an empty batch")
        keys: dict[bytes, int] = {}
        by_object: dict[int, bytes] = {}  # the same array object in many samples: hash it once
        unique: list[Any] = []
        unique_ids: list[tuple[str, int]] = []
        frame_index: list[Tensor] = []
        rows: list[list[int]] = []
        for b, sample in enumerate(samples):
            frames = sample.get("frames")
            if frames is None or len(frames) == 0:
                raise NavmemError(f"sample {b}: 'frames' is missing or empty (the current frame is needed)")
            ids = sample.get("frame_ids")
            if ids is None and features is not None:
                raise NavmemError(f"sample {b}: no 'frame_ids', so its frames cannot be found in the feature cache")
            if ids is not None and len(ids) != len(frames):
                raise NavmemError(f"sample {b}: {len(ids)} frame_ids for {len(frames)} frames")
            indices = []
            for j, frame in enumerate(frames):
                if ids is not None:
                    # a stable (episode_id, frame index) id, as navmem.data.loaders.imitation gives: no hashing
                    key = repr((str(ids[j][0]), int(ids[j][1]))).encode()
                else:
                    key = by_object.get(id(frame))
                    if key is None:
                        key = by_object[id(frame)] = _frame_key(frame)
                if key not in keys:
                    keys[key] = len(unique)
                    unique.append(frame)
                    if ids is not None:
                        unique_ids.append((str(ids[j][0]), int(ids[j][1])))
                indices.append(keys[key])
            frame_index.append(torch.tensor(indices, dtype=torch.long))
            rows.append(self.input_ids(str(sample.get("instruction", "")), self.layout(len(indices))))
        longest = max(len(r) for r in rows)
        input_ids = torch.full((len(rows), longest), self.pad_token_id, dtype=torch.long)
        attention = torch.zeros((len(rows), longest), dtype=torch.long)
        for b, row in enumerate(rows):
            input_ids[b, : len(row)] = torch.tensor(row)
            attention[b, : len(row)] = 1
        batch: dict[str, Any] = {
            "input_ids": input_ids,
            "attention_mask": attention,
            "last_index": torch.tensor([len(r) - 1 for r in rows], dtype=torch.long),
            "frame_index": frame_index,
        }
        if features is not None:
            batch["vision_features"] = features.lookup(unique_ids)
        else:
            batch["pixel_values"] = self.preprocess(unique)
        if all("action" in s for s in samples):
            try:
                batch["actions"] = torch.tensor([int(Action.parse(s["action"])) for s in samples], dtype=torch.long)
            except (NavmemError, ValueError, KeyError) as exc:
                raise NavmemError(f"sample action: {exc}") from None
        weights = [float(s.get("weight", 1.0)) for s in samples]
        if any(not np.isfinite(w) or w < 0 for w in weights):
            raise NavmemError(f"sample weights must be finite and >= 0, got {weights}")
        batch["weights"] = torch.tensor(weights, dtype=torch.float32)
        if all("episode_id" in s for s in samples):
            batch["episode_ids"] = [str(s["episode_id"]) for s in samples]
        bins = self.config.aux_target_bins
        if bins and any(s.get("target_fraction") is not None for s in samples):
            batch["target_bins"] = torch.tensor(
                [target_bin(s.get("target_fraction"), s.get("target_x"), bins) for s in samples], dtype=torch.long)
        if self.config.aux_semantic_weight > 0 and any(s.get("category_grid") for s in samples):
            side = pooled_side(self.image_size, self.patch_size)
            batch["semantic_grids"] = torch.from_numpy(
                np.stack([pool_category_grid(s.get("category_grid"), side) for s in samples]))
        return batch

    __call__ = collate

    # ---- files ---------------------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path) -> None:
        """The tokenizer files (into a directory the caller renames into place)."""
        self.tokenizer.save_pretrained(str(directory))

    @staticmethod
    def load_tokenizer(directory: str | Path) -> Any:
        """The tokenizer saved by `save_pretrained` (local files only)."""
        from transformers import PreTrainedTokenizerFast

        path = Path(directory)
        if not (path / "tokenizer.json").is_file():
            raise NavmemError(f"{path}: no tokenizer.json (not a hiermem checkpoint's tokenizer)")
        try:
            return PreTrainedTokenizerFast.from_pretrained(str(path), local_files_only=True)
        except (OSError, ValueError, json.JSONDecodeError) as exc:
            raise NavmemError(f"{path}: unreadable tokenizer ({type(exc).__name__})") from None


TARGET_MIN_FRACTION = 5e-4  # of the frame: 8 pixels of a 128² render; fewer reads as "not in view"


def target_bin(fraction: float | None, x: float | None, bins: int) -> int:
    """The auxiliary head's class: 0 the goal is not in view, 1..bins the column bin of its centre.

    -1 (ignored by the loss) when the sample has no target record.
    """
    if fraction is None:
        return -1
    if float(fraction) < TARGET_MIN_FRACTION or x is None:
        return 0
    return 1 + min(bins - 1, max(0, int((float(x) + 1.0) / 2.0 * bins)))


def _frame_key(frame: Any) -> bytes:
    """A content key of one frame: equal pixels → equal key, whatever object carries them."""
    if isinstance(frame, Tensor):
        arr = frame.detach().cpu().contiguous().numpy()
    elif isinstance(frame, np.ndarray):
        arr = np.ascontiguousarray(frame)
    else:
        raise NavmemError(f"frame: expected a uint8 array or a tensor, got {type(frame).__name__}")
    head = f"{arr.dtype.str}{arr.shape}".encode()
    return head + hashlib.blake2b(arr.tobytes(), digest_size=16).digest()
