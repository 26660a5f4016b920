"""The navigator on cached backbone features: the same visual tokens, prompt embeddings and loss as on the frames
they were computed from, and a collator that batches features by frame key."""

from __future__ import annotations

import pytest
import torch

from navmem.errors import NavmemError
from navmem.policies.astra.processing import AstraCollator
from navmem.policies.astra.tiny import tiny_navigator


class _Table:
    """A stand-in feature cache: a fixed tensor per (episode_id, frame) key."""

    def __init__(self, table: dict) -> None:
        self.table = table

    def __contains__(self, key) -> bool:
        return key in self.table

    def lookup(self, keys):
        return torch.stack([self.table[k] for k in keys])


def _items(frames_of, episode: str = "ep", n: int = 3):
    """Two samples of one episode whose memories overlap (frames 1 and 2 shared)."""
    frames = frames_of(n + 1, 64, 96, seed=3)
    keys = [(episode, 10 * i) for i in range(n + 1)]
    answer = "The target is at <coordinate>1.25, -3.50</coordinate>."
    out = []
    for sid, span in (("a", slice(0, n)), ("b", slice(1, n + 1))):
        idx = list(range(n + 1))[span]
        out.append({"sample_id": sid, "instruction": "find the sofa", "answer": answer, "answer_kind": "target",
                    "frames": frames[idx], "poses": [((0.5 * i, 0.0, -0.25 * i), 0.1 * i) for i in idx],
                    "goal_image": False, "memory_frames": idx, "frame_keys": [keys[i] for i in idx]})
    return out, dict(zip(keys, frames))


def test_features_stand_in_for_frames_with_the_same_loss(frames_of):
    nav = tiny_navigator(rate=16, seed=4, frame_size=(64, 96)).eval()
    items, by_key = _items(frames_of)
    collator = AstraCollator.for_navigator(nav, (64, 96))
    pixels = collator(items)
    with torch.no_grad():
        table = {k: nav.backbone(f[None])[0] for k, f in by_key.items()}  # what a cache would hold
    cached = AstraCollator(nav.tokenizer, collator.tokens_per_frame, features=_Table(table))(
        [dict(it, frames=None) for it in items])
    assert cached["frames"] is None and "backbone_features" not in pixels
    assert cached["backbone_features"].shape == (4, 32, 4, 6)  # each distinct frame once
    assert torch.equal(cached["frame_index"], pixels["frame_index"])
    assert torch.equal(cached["input_ids"], pixels["input_ids"])
    with torch.no_grad():
        by_pixels = nav(pixels["input_ids"], frames=pixels["frames"], labels=pixels["labels"],
                        attention_mask=pixels["attention_mask"], frame_index=pixels["frame_index"]).loss
        by_features = nav(cached["input_ids"], backbone_features=cached["backbone_features"], labels=cached["labels"],
                          attention_mask=cached["attention_mask"], frame_index=cached["frame_index"]).loss
        assert abs(float(by_pixels) - float(by_features)) < 1e-5
        frames = pixels["frames"]
        feats = nav.backbone(frames)
        torch.testing.assert_close(nav.visual_tokens(backbone_features=feats), nav.visual_tokens(frames),
                                   atol=1e-5, rtol=0)
        ids = items[0]
        prompt = collator.prompt(ids)
        e1, p1, n1 = nav.segment_embeddings(prompt.input_ids, ids["frames"], 7)
        e2, p2, n2 = nav.segment_embeddings(prompt.input_ids, None, 7, backbone_features=nav.backbone(ids["frames"]))
        assert n1 == n2 and torch.equal(p1, p2)
        torch.testing.assert_close(e1, e2, atol=1e-5, rtol=0)


def test_trainable_astra_passes_features_through(frames_of):
    from navmem.policies.astra.trainable import AstraTrainConfig, TrainableAstra

    policy = TrainableAstra(AstraTrainConfig(frame_height=64, frame_width=96)).eval()
    nav = policy.navigator
    items, by_key = _items(frames_of)
    collator = AstraCollator.for_navigator(nav, (64, 96))
    with torch.no_grad():
        table = {k: nav.backbone(f[None])[0] for k, f in by_key.items()}
        features = AstraCollator(nav.tokenizer, collator.tokens_per_frame, features=_Table(table))
        a = float(policy.loss(collator(items)))
        b = float(policy.loss(features([dict(it, frames=None) for it in items])))
    assert abs(a - b) < 1e-5


def test_bad_features_are_refused_by_name(frames_of):
    nav = tiny_navigator(rate=16, seed=4, frame_size=(64, 96)).eval()
    frames = frames_of(2, 64, 96)
    feats = nav.backbone(frames)
    with pytest.raises(NavmemError, match="channels"):
        nav.visual_tokens(backbone_features=feats[:, :16])
    with pytest.raises(NavmemError, match="4x5 patch grid"):
        nav.visual_tokens(backbone_features=feats[..., :5])
    with pytest.raises(NavmemError, match="one of them"):
        nav.visual_tokens(frames, backbone_features=feats)
    with pytest.raises(NavmemError, match="rate 1"):
        tiny_navigator(rate=1, seed=4).visual_tokens(backbone_features=feats)
    items, _ = _items(frames_of)
    with pytest.raises(NavmemError, match="cached features"):
        AstraCollator(nav.tokenizer, 1)([dict(it, frames=None) for it in items])
