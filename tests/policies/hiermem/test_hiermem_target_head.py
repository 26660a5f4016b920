"""The auxiliary "where is the goal in this frame" head: its labels, its loss, and that inference ignores it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from navmem.errors import NavmemError
from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.processing import TARGET_MIN_FRACTION, target_bin
from navmem.policies.hiermem.tiny import tiny_policy
from navmem.sim.semantic_labels import target_view


def test_target_view_counts_the_goal_pixels_and_their_mean_column() -> None:
    semantic = np.full((4, 8), -1, dtype=np.int32)
    semantic[1:3, 6:8] = 7  # four pixels in columns 6 and 7 of 8
    semantic[0, 0] = 3  # another object
    fraction, x = target_view(semantic, 7)
    assert fraction == pytest.approx(4 / 32)
    # column centres 6.5 and 7.5 of 8 -> mean 7.0 / 8 * 2 - 1
    assert x == pytest.approx(7.0 / 8 * 2 - 1)
    assert target_view(semantic, 9) == (0.0, None)
    assert target_view(semantic, None) == (0.0, None)


@pytest.mark.parametrize(("fraction", "x", "expected"), [
    (None, None, -1),  # no record: ignored by the loss
    (0.0, None, 0),  # not in view
    (TARGET_MIN_FRACTION / 2, 0.0, 0),  # a few pixels read as not in view
    (0.01, -1.0, 1),
    (0.01, -0.61, 1),
    (0.01, -0.59, 2),
    (0.01, 0.0, 3),
    (0.01, 0.99, 5),
    (0.01, 1.0, 5),
])
def test_target_bin_splits_the_frame_into_equal_columns(fraction, x, expected) -> None:
    assert target_bin(fraction, x, 5) == expected


def _samples(frames, with_targets: bool) -> list[dict]:
    out = []
    for episode in range(2):
        fr = frames(4, seed=episode)
        for step in range(4):
            s = {"frames": fr[: step + 1], "instruction": f"move to the chair {episode}", "action": step % 4,
                 "frame_ids": [(f"e{episode}", i) for i in range(step + 1)], "episode_id": f"e{episode}"}
            if with_targets:
                s["target_fraction"], s["target_x"] = (0.02, -0.9 + 0.5 * step) if step else (0.0, None)
            out.append(s)
    return out


def test_the_loss_adds_the_weighted_target_cross_entropy(frames) -> None:
    config = HierMemConfig(window=2, long_term=2, frame_size=32, train_vision_tower=True, aux_target_bins=5,
                           aux_weight=0.5)
    policy = tiny_policy(config, seed=0).train()
    batch = policy.processor.collate(_samples(frames, True))
    assert batch["target_bins"].tolist() == [0, 2, 3, 5] * 2  # x = -0.4, 0.1, 0.6
    total = policy.loss(batch)
    with torch.no_grad():
        hidden = policy.last_hidden(batch)
        target_ce = F.cross_entropy(policy.target_head(hidden), batch["target_bins"])
        plain = policy.loss(batch)  # no grad: the auxiliary term is a training signal only
    assert float(total.detach()) == pytest.approx(float(plain) + 0.5 * float(target_ce), rel=1e-5)
    total.backward()
    assert policy.target_head.weight.grad is not None and float(policy.target_head.weight.grad.abs().sum()) > 0


def test_without_target_records_the_head_adds_nothing_but_keeps_its_gradient_defined(frames) -> None:
    config = HierMemConfig(window=2, long_term=2, frame_size=32, train_vision_tower=True, aux_target_bins=5)
    policy = tiny_policy(config, seed=0).train()
    batch = policy.processor.collate(_samples(frames, False))
    assert "target_bins" not in batch
    loss = policy.loss(batch)
    loss.backward()
    assert policy.target_head.weight.grad is not None
    assert float(policy.target_head.weight.grad.abs().sum()) == 0.0


def test_the_head_does_not_change_the_action_logits(frames) -> None:
    base = tiny_policy(HierMemConfig(window=2, long_term=2, frame_size=32), seed=0)
    with_head = tiny_policy(HierMemConfig(window=2, long_term=2, frame_size=32, aux_target_bins=3), seed=0)
    batch = base.processor.collate(_samples(frames, True))
    with torch.no_grad():
        assert torch.equal(base.action_logits(batch), with_head.action_logits(batch))
    assert "target_head.weight" in with_head.trainable_state_dict()


@pytest.mark.parametrize(("field", "value"), [("aux_target_bins", -1), ("aux_weight", -0.5), ("aux_weight", "x")])
def test_bad_auxiliary_settings_are_refused_by_name(field, value) -> None:
    with pytest.raises(NavmemError, match=field):
        HierMemConfig(**{field: value})


def _slow_category_grid(semantic, classes, cells):
    """`category_grid` cell by cell with Python counters (the independent computation)."""
    from collections import Counter

    from navmem.sim.semantic_labels import FURNITURE_MIN_FRACTION, STRUCTURE_CLASSES, semantic_classes

    n = len(semantic_classes())
    first_structure = n - len(STRUCTURE_CLASSES)
    h, w = semantic.shape
    out = np.zeros((cells, cells), np.uint8)
    for ci in range(cells):
        for cj in range(cells):
            counts = Counter()
            total = 0
            for r in range(h):
                for c in range(w):
                    if r * cells // h == ci and c * cells // w == cj:
                        counts[classes.get(int(semantic[r, c]), 0)] += 1
                        total += 1
            furniture = {k: v for k, v in counts.items() if 1 <= k < first_structure}
            structure = {k: v for k, v in counts.items() if k >= first_structure}
            if furniture and max(furniture.values()) >= max(1, total * FURNITURE_MIN_FRACTION):
                out[ci, cj] = min(furniture, key=lambda k: (-furniture[k], k))
            elif structure:
                out[ci, cj] = min(structure, key=lambda k: (-structure[k], k))
    return out


def test_category_grid_matches_a_cell_by_cell_count() -> None:
    from navmem.sim.semantic_labels import category_grid

    rng = np.random.default_rng(3)
    semantic = rng.choice([-1, 4, 5, 6, 7], size=(36, 36), p=[0.1, 0.5, 0.3, 0.08, 0.02])
    classes = {4: 52, 5: 54, 6: 3, 7: 17}  # wall, floor and two furniture classes
    np.testing.assert_array_equal(category_grid(semantic, classes, cells=6),
                                  _slow_category_grid(semantic, classes, 6))


def test_the_token_grid_pools_the_label_grid_furniture_first() -> None:
    from navmem.policies.hiermem.processing import pool_category_grid
    from navmem.sim.semantic_labels import GRID

    cells = np.full((GRID, GRID), 52, np.uint8)  # wall everywhere
    cells[0, 0] = 9  # one furniture cell in the top-left token
    cells[GRID - 1, GRID - 1] = 54  # floor in one cell of the bottom-right token: wall still wins there
    pooled = pool_category_grid(cells.tobytes().hex(), 3)
    assert pooled.tolist() == [[9, 52, 52], [52, 52, 52], [52, 52, 52]]
    assert (pool_category_grid(None, 3) == -1).all()
    with pytest.raises(NavmemError, match="does not divide"):
        pool_category_grid(cells.tobytes().hex(), 5)


def test_the_semantic_head_is_trained_on_the_current_frames_tokens(frames) -> None:
    from navmem.sim.semantic_labels import GRID

    config = HierMemConfig(window=2, long_term=2, frame_size=32, train_vision_tower=True, aux_semantic_weight=1.0)
    policy = tiny_policy(config, seed=0).train()
    samples = _samples(frames, True)
    for k, s in enumerate(samples):
        s["category_grid"] = np.full((GRID, GRID), k % 5, np.uint8).tobytes().hex()
    batch = policy.processor.collate(samples)
    side = policy.grid_side
    assert batch["semantic_grids"].shape == (len(samples), side, side)
    loss = policy.loss(batch)
    with torch.no_grad():
        _, features = policy._last_hidden_and_features(batch)
        current = torch.stack([ix[-1] for ix in batch["frame_index"]])
        logits = policy.semantic_head(features[current], policy.llava.get_input_embeddings())
        expected = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), batch["semantic_grids"].reshape(-1))
        plain = policy.loss(batch)
    assert float(loss.detach()) == pytest.approx(float(plain) + float(expected), rel=1e-5)


def test_the_tied_semantic_head_scores_tokens_against_the_class_names_word_embeddings(frames) -> None:
    from navmem.sim.semantic_labels import semantic_classes

    config = HierMemConfig(window=2, long_term=2, frame_size=32, aux_semantic_weight=1.0, aux_semantic_tied=True)
    policy = tiny_policy(config, seed=0)
    head, embed = policy.semantic_head, policy.llava.get_input_embeddings()
    tok = policy.processor.tokenizer
    features = torch.randn(3, policy.hidden_size)
    with torch.no_grad():
        logits = head(features, embed)
        for c, name in enumerate(semantic_classes()):
            ids = tok(" " + name, add_special_tokens=False)["input_ids"]
            word = embed.weight[ids].mean(0)
            cos = F.cosine_similarity(features, word[None], dim=-1)
            assert torch.allclose(logits[:, c], head.log_scale.exp() * cos + head.bias[c], atol=1e-5)
    # training the head moves the word embeddings too: that is the point of tying them
    head(features, embed).sum().backward()
    assert embed.weight.grad is not None and float(embed.weight.grad.abs().sum()) > 0
