"""Astra's processing: tokenizer checks, and the collator that turns model-agnostic samples into tensors.

`navmem.data.loaders.coordinate.CoordinateDataset` yields samples that know nothing of a model: frames as float
(N, 3, H, W) in [0, 1], the poses they were taken at, the instruction and the answer text.
`AstraCollator` writes each sample as AstraNav-Memory's prompt in Qwen2.5-VL's chat layout
(`navmem.policies.astra.prompt`), with as many image placeholders per frame as the navigator spends,
labels masked to the answer, then right-pads the batch (`input_ids` with the pad id, `labels` with
-100, `attention_mask` 0) and concatenates every row's frames in row order, which is the order
`QwenNavigator.forward` consumes them. Samples that say which stored frame each of theirs is
(`frame_keys`) share frames: the batch holds each distinct frame once and `frame_index` maps the
rows' frames onto them, so samples of one episode, whose memories overlap, encode a frame once.
Given the frozen backbone's cached features (``features``: `navmem.policies.feature_caches.FeatureCaches`
over a feature cache per dataset), the batch carries ``backbone_features`` (U, C, Hp, Wp) of those
distinct frames in place of ``frames``, and samples need not hold pixels at all (``frames`` None).

`NavProcessor` checks that a tokenizer speaks Qwen's special tokens, adds the `<coordinate>` tags when
missing, and saves/loads it inside a checkpoint.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from navmem.errors import NavmemError
from navmem.files import atomic_write_json
from navmem.policies.astra.prompt import GOAL_IMAGE_TEXT, IGNORE_INDEX, build_navigation_prompt, format_pose
from navmem.policies.coordinates import CLOSE_TAG, OPEN_TAG

COORDINATE_TAGS = (OPEN_TAG, CLOSE_TAG)


class AstraCollator:
    """Model-agnostic coordinate samples → the navigator's batch (see the module doc)."""

    def __init__(self, tokenizer: Any, tokens_per_frame: int, features: Any = None) -> None:
        """`tokens_per_frame`: the navigator's count at the samples' frame size (`for_navigator` computes it);
        `features`: what gives the backbone features of (episode_id, frame) keys (``lookup``), or None."""
        if isinstance(tokens_per_frame, bool) or not isinstance(tokens_per_frame, int) or tokens_per_frame < 1:
            raise NavmemError(f"tokens_per_frame must be an integer >= 1, got {tokens_per_frame!r}")
        self.tokenizer = tokenizer
        self.tokens_per_frame = tokens_per_frame
        self.pad_token_id = int(tokenizer.pad_token_id)
        self.features = features

    @classmethod
    def for_navigator(cls, navigator: Any, frame_size: tuple[int, int], tokenizer: Any = None) -> AstraCollator:
        """A collator for `navigator` at frames of `frame_size` (H, W); its own tokenizer unless one is given."""
        tokenizer = tokenizer if tokenizer is not None else navigator.tokenizer
        if tokenizer is None:
            raise NavmemError("the navigator has no tokenizer attached; pass tokenizer=...")
        return cls(tokenizer, int(navigator.tokens_per_frame(*frame_size)))

    def prompt(self, item: dict[str, Any]) -> Any:
        """One sample's `NavPrompt`: goal image first (when the sample has one), then one segment per pose."""
        poses: list[Any] = [format_pose(position, heading) for position, heading in item["poses"]]
        if item["goal_image"]:
            poses.insert(0, GOAL_IMAGE_TEXT)
        if len(poses) != _count(item):
            raise NavmemError(f"sample {item['sample_id']!r}: {_count(item)} frames but {len(poses)} poses/goal images")
        return build_navigation_prompt(self.tokenizer, item["instruction"], poses, self.tokens_per_frame, item["answer"],
                                       frontiers=item.get("frontiers") or None)

    def __call__(self, items: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """input_ids, labels, attention_mask (B, L); frames (ΣN, 3, H, W) or None; num_frames (B,); sample_ids."""
        if not items:
            raise NavmemError("cannot collate an empty batch")
        prompts = [self.prompt(it) for it in items]
        longest = max(int(p.input_ids.shape[0]) for p in prompts)
        ids = torch.full((len(items), longest), self.pad_token_id, dtype=torch.long)
        labels = torch.full((len(items), longest), IGNORE_INDEX, dtype=torch.long)
        mask = torch.zeros((len(items), longest), dtype=torch.long)
        for b, p in enumerate(prompts):
            n = int(p.input_ids.shape[0])
            ids[b, :n] = p.input_ids
            labels[b, :n] = p.labels
            mask[b, :n] = 1
        num_frames = torch.tensor([_count(it) for it in items], dtype=torch.long)
        batch = {"input_ids": ids, "labels": labels, "attention_mask": mask, "frames": None, "frame_index": None,
                 "num_frames": num_frames, "sample_ids": [it["sample_id"] for it in items]}
        if self.features is not None:
            if not all("frame_keys" in it for it in items):
                raise NavmemError("cached backbone features need samples that name their frames (frame_keys)")
            keys, batch["frame_index"] = _shared_keys(items)
            if keys:
                batch["backbone_features"] = self.features.lookup(keys)
            return batch
        if any(it["frames"] is None for it in items):
            raise NavmemError("samples without pixels (frames None) need the collator's cached features")
        chunks = [it["frames"] for it in items if it["frames"].shape[0]]
        if chunks and len({tuple(c.shape[-2:]) for c in chunks}) > 1:
            sizes = sorted({tuple(c.shape[-2:]) for c in chunks})
            raise NavmemError(f"frames of one batch must share a size, got {sizes}; set the dataset's frame_size")
        if all("frame_keys" in it for it in items):
            batch["frames"], batch["frame_index"] = _shared_frames(items)
        elif chunks:
            batch["frames"] = torch.cat(chunks)
        return batch


def _count(item: dict[str, Any]) -> int:
    """The frames a sample shows (its keys when it holds no pixels)."""
    return len(item["frame_keys"]) if item["frames"] is None else int(item["frames"].shape[0])


def _shared_keys(items: Sequence[dict[str, Any]]) -> tuple[list[tuple[str, int]], Any]:
    """The batch's distinct (episode_id, frame) keys in first-seen order, and every row's frame's index among them."""
    slot: dict[tuple[str, int], int] = {}
    index = []
    for it in items:
        for key in it["frame_keys"]:
            index.append(slot.setdefault((str(key[0]), int(key[1])), len(slot)))
    return list(slot), (torch.tensor(index, dtype=torch.long) if index else None)


def _shared_frames(items: Sequence[dict[str, Any]]) -> tuple[Any, Any]:
    """Each distinct frame of the batch once, and the index of every row's frame among them (row order)."""
    first: dict[tuple[str, int], Any] = {}  # each key's frame, in first-seen order (the keys' order)
    for it in items:
        if len(it["frame_keys"]) != int(it["frames"].shape[0]):
            raise NavmemError(f"sample {it['sample_id']!r}: {len(it['frame_keys'])} frame keys for "
                              f"{it['frames'].shape[0]} frames")
        for k, key in enumerate(it["frame_keys"]):
            first.setdefault((str(key[0]), int(key[1])), it["frames"][k])
    if not first:
        return None, None
    return torch.stack(list(first.values())), _shared_keys(items)[1]


class NavProcessor:
    """The tokenizer a navigator speaks, checked for Qwen's special tokens. Saved inside a checkpoint."""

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
        out.mkdir(parents=True, exist_ok=True)  # inside a checkpoint's temporary directory
        self.tokenizer.save_pretrained(str(out))
        atomic_write_json(out / "navmem_processor.json", {"coordinate_tags": list(COORDINATE_TAGS)}, indent=None)
