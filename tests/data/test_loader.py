"""Loaders: stored samples → model-agnostic coordinate samples / action histories, memory-length sampling,
determinism, and the acceptance check: a loader batch, collated by the astra policy, through the tiny
navigator's forward gives a finite loss."""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence

import numpy as np
import pytest
import torch

from navmem.data.loaders.action import ActionCollator, ActionDataset
from navmem.data.loaders.coordinate import CoordinateDataset, navigator_frame_size
from navmem.data.loaders.samples import choose_memory_length, make_dataloader, slice_memory
from navmem.data.store.shard import Shard
from navmem.errors import NavmemError
from navmem.policies.astra.processing import AstraCollator
from navmem.policies.astra.prompt import GOAL_IMAGE_TEXT, IGNORE_INDEX, format_pose
from navmem.policies.astra.tiny import tiny_navigator, tiny_tokenizer

H, W = 48, 64  # stored frame size
NAV_SIZE = (64, 96)  # the navigator's frame size (the loader resizes)


def make_shard(house_seed: int = 3, n_frames: int = 12) -> Shard:
    """Two episodes; frame t of episode k is a random image; poses walk along -z and turn."""
    rng = np.random.default_rng(house_seed)
    shard = Shard(scene_id=f"house_{house_seed:05d}", rejected=Counter())
    for k, (pipeline, split) in enumerate((("frontier", "train"), ("lifelong", "val_unseen"))):
        eid = f"h{house_seed}-e{k}"
        shard.frames[eid] = rng.integers(0, 256, size=(n_frames, H, W, 3), dtype=np.uint8)
        shard.episodes.append(dict(episode_id=eid, scene_id=shard.scene_id, split=split,
                                   pipeline=pipeline, instruction="find a chair", num_steps=2 * n_frames,
                                   info_json="{}"))
        for t in range(2 * n_frames):  # every other step keeps a frame
            shard.steps.append(dict(episode_id=eid, step_index=t, x=0.1 * t + k, y=0.0, z=-0.2 * t,
                                    heading=0.3 * t, action=t % 4, frame_index=t // 2 if t % 2 == 0 else -1))

        def sample(sid: str, **kw: object) -> dict:
            base = dict(sample_id=sid, episode_id=eid, pipeline=pipeline, instruction="find a chair",
                        goal_kind="category", goal_category="chair", answer="", answer_kind="action",
                        answer_x=None, answer_y=None, memory_frames=[], target_action=-1, goal_image_frame=-1,
                        extra_json=json.dumps({}))
            base.update(kw)
            return base

        for t in (1, 4, 9):
            shard.samples.append(sample(f"{eid}-f{t}", answer="<coordinate>1.25, -3.50</coordinate>",
                                        answer_kind="frontier", answer_x=1.25, answer_y=-3.5,
                                        memory_frames=list(range(t + 1))))
        shard.samples.append(sample(f"{eid}-img", goal_kind="image", answer="<coordinate>0.50, 2.00</coordinate>",
                                    answer_kind="target", answer_x=0.5, answer_y=2.0, memory_frames=[2, 3, 4],
                                    goal_image_frame=7))
        for t in range(n_frames):
            shard.samples.append(sample(f"{eid}-a{t}", memory_frames=list(range(t + 1)), target_action=t % 4))
    return shard


class MemoryReader:
    """The store reader's surface, in memory: row lists and frames(episode_id, indices)."""

    def __init__(self, shard: Shard) -> None:
        self.samples, self.steps, self.episodes = shard.samples, shard.steps, shard.episodes
        self._frames = shard.frames
        self.calls: list[tuple[str, list[int]]] = []

    def frames(self, episode_id: str, indices: Sequence[int]) -> np.ndarray:
        self.calls.append((episode_id, list(indices)))
        return self._frames[episode_id][list(indices)]


@pytest.fixture(scope="module")
def shard() -> Shard:
    return make_shard()


@pytest.fixture(scope="module")
def tok():
    return tiny_tokenizer()


@pytest.fixture(scope="module")
def nav():
    return tiny_navigator(rate=16, seed=0, frame_size=NAV_SIZE).eval()  # eval: no batch-dependent layers


def _pose_of(shard: Shard, eid: str, frame: int) -> str:
    step = next(s for s in shard.steps if s["episode_id"] == eid and s["frame_index"] == frame)
    return format_pose((step["x"], step["y"], step["z"]), step["heading"])


def _prompt(tok, item, tokens_per_frame: int = 1):
    """The astra prompt of one model-agnostic sample."""
    return AstraCollator(tok, tokens_per_frame).prompt(item)


# ----------------------------------------------------------------------------------- coordinates
def test_coordinate_item_frames_poses_prompt_and_labels(shard, tok):
    ds = CoordinateDataset(MemoryReader(shard), frame_size=(H, W))
    assert len(ds) == 8  # 3 frontier + 1 image-goal sample per episode; action samples are not served
    item = ds[1]  # episode 0, frontier sample at t=4: frames 0..4
    assert item["sample_id"] == "h3-e0-f4" and item["memory_frames"] == [0, 1, 2, 3, 4]
    expected = torch.from_numpy(shard.frames["h3-e0"][:5]).permute(0, 3, 1, 2).float() / 255.0
    assert torch.equal(item["frames"], expected)
    # model-agnostic: the poses as numbers, the answer as text, nothing tokenised
    step = next(s for s in shard.steps if s["episode_id"] == "h3-e0" and s["frame_index"] == 2)
    assert item["poses"][2] == ((step["x"], step["y"], step["z"]), step["heading"]) and len(item["poses"]) == 5
    assert item["answer"] == "<coordinate>1.25, -3.50</coordinate>" and item["goal_image"] is False
    assert "input_ids" not in item
    prompt = _prompt(tok, item, 2)
    text = tok.decode(prompt.input_ids)
    assert text.startswith("<|im_start|>system\n") and "Instruction: find a chair\n" in text
    for f in range(5):  # the pose each frame was taken at (frame f is step 2f), in order
        assert f"{_pose_of(shard, 'h3-e0', f)}<|vision_start|><|image_pad|><|image_pad|><|vision_end|>" in text
    positions = [text.index(_pose_of(shard, "h3-e0", f)) for f in range(5)]
    assert positions == sorted(positions)
    assert "pose x=0.40 y=-0.80 heading=" + str(round(np.degrees(0.3 * 4)) % 360) in text  # frame 2 = step 4
    answer = prompt.labels[prompt.labels != IGNORE_INDEX]
    assert tok.decode(answer) == "<coordinate>1.25, -3.50</coordinate><|im_end|>"
    assert torch.equal(prompt.input_ids[-len(answer) :], answer)


def test_sentence_answers_and_image_goals(shard, tok):
    ds = CoordinateDataset(MemoryReader(shard), (H, W), answer_style="sentence")
    item = ds[3]  # the image-goal sample: goal frame 7 first, then memory 2, 3, 4
    assert item["goal_image"] and item["frames"].shape[0] == 4 and len(item["poses"]) == 3
    text = tok.decode(_prompt(tok, item).input_ids)
    assert text.count("<|image_pad|>") == 4
    assert f"\n{GOAL_IMAGE_TEXT}<|vision_start|>" in text
    assert torch.equal(item["frames"][0], torch.from_numpy(shard.frames["h3-e0"][7]).permute(2, 0, 1).float() / 255)
    assert item["answer"] == "The target is at <coordinate>0.50, 2.00</coordinate>."
    no_goal = CoordinateDataset(MemoryReader(shard), (H, W), include_goal_image=False)[3]
    assert no_goal["frames"].shape[0] == 3 and not no_goal["goal_image"]
    with pytest.raises(NavmemError, match="answer_style 'prose' is not one of 'stored', 'sentence'"):
        CoordinateDataset(MemoryReader(shard), (H, W), answer_style="prose")


def test_frames_are_resized_into_unit_range(tok):
    shard = make_shard()
    shard.frames["h3-e0"][:] = 200  # a constant image stays constant under any resampling
    item = CoordinateDataset(MemoryReader(shard), NAV_SIZE)[0]
    assert item["frames"].shape == (2, 3, *NAV_SIZE)
    assert torch.allclose(item["frames"], torch.full_like(item["frames"], 200 / 255), atol=1e-5)


def test_filters_by_split_and_pipeline(shard, tok):
    reader = MemoryReader(shard)
    assert {CoordinateDataset(reader, None, splits=["val_unseen"])[i]["sample_id"][:5] for i in range(4)} == {"h3-e1"}
    assert len(CoordinateDataset(reader, None, pipelines=["frontier"])) == 4
    assert len(ActionDataset(reader, splits=["train"])) == 12


def test_memory_length_sampling(shard, tok):
    rng = np.random.default_rng(0)
    draws = Counter(choose_memory_length([2, 4, 8], 100, rng) for _ in range(3000))
    assert set(draws) == {2, 4, 8} and min(draws.values()) > 900  # uniform over the list
    assert choose_memory_length([2, 50], 5, np.random.default_rng(1)) in (2, 5)  # capped at the history
    assert choose_memory_length(None, 7, rng) == 7
    assert slice_memory([3, 4, 5, 6], 2) == [5, 6] and slice_memory([3, 4], 0) == []

    ds = CoordinateDataset(MemoryReader(shard), None, memory_lengths=[2, 4], seed=5)
    seen = set()
    for epoch in range(6):
        ds.set_epoch(epoch)
        item = ds[2]  # history frames 0..9
        assert item["memory_frames"] in ([8, 9], [6, 7, 8, 9])
        assert item["frames"].shape[0] == len(item["memory_frames"])
        assert tok.decode(_prompt(tok, item).input_ids).count("<|vision_start|>") == len(item["memory_frames"])
        seen.add(len(item["memory_frames"]))
    assert seen == {2, 4}
    with pytest.raises(NavmemError, match="memory_lengths"):
        CoordinateDataset(MemoryReader(shard), None, memory_lengths=[0, 4])


def test_same_seed_same_items_and_order(shard, tok):
    def run(seed: int) -> tuple[list[str], list[list[int]]]:
        ds = CoordinateDataset(MemoryReader(shard), None, memory_lengths=[1, 2, 3], seed=seed)
        loader = make_dataloader(ds, AstraCollator(tok, 1), batch_size=3, seed=seed, epoch=1)
        ids = [sid for batch in loader for sid in batch["sample_ids"]]
        return ids, [ds[i]["memory_frames"] for i in range(len(ds))]

    a, b, c = run(1), run(1), run(2)
    assert a == b
    assert sorted(a[0]) == sorted(c[0]) and (a[0] != c[0] or a[1] != c[1])


def test_loader_batch_through_tiny_navigator_gives_finite_loss(shard, tok, nav):
    reader = MemoryReader(shard)
    size = navigator_frame_size(nav, reader)
    ds = CoordinateDataset(reader, size, memory_lengths=[2, 3], seed=0)
    collate = AstraCollator.for_navigator(nav, size)
    assert size == NAV_SIZE and collate.tokens_per_frame == nav.tokens_per_frame(*NAV_SIZE)
    batch = collate([ds[i] for i in (0, 3, 6)])
    assert batch["frames"].shape[-2:] == NAV_SIZE
    out = nav(batch["input_ids"], batch["frames"], labels=batch["labels"], attention_mask=batch["attention_mask"])
    assert torch.isfinite(out.loss) and out.loss.item() > 0
    out.loss.backward()
    grads = [p.grad for p in nav.compressor.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    nav.zero_grad(set_to_none=True)
    # Padding is invisible: each row's logits equal that row run alone.
    with torch.no_grad():
        batched = nav(batch["input_ids"], batch["frames"], attention_mask=batch["attention_mask"]).logits
        offset = 0
        for b in range(3):
            n, k = int(batch["attention_mask"][b].sum()), int(batch["num_frames"][b])
            alone = nav(batch["input_ids"][b : b + 1, :n], batch["frames"][offset : offset + k]).logits
            offset += k
            assert torch.allclose(batched[b, :n], alone[0], atol=1e-4)


# ----------------------------------------------------------------------------------- actions
def test_action_dataset_and_collator(shard, tok):
    ds = ActionDataset(MemoryReader(shard), max_history=4)
    assert len(ds) == 24  # action samples only
    items = [ds[0], ds[6]]  # histories of 1 and 7 (capped to 4) frames
    assert items[0]["memory_frames"] == [0] and items[1]["memory_frames"] == [3, 4, 5, 6]
    assert [it["action"] for it in items] == [0, 2]
    batch = ActionCollator(tok)(items)
    assert batch["frames"].shape == (2, 4, 3, H, W)
    assert batch["frame_mask"].tolist() == [[False, False, False, True], [True] * 4]
    current = torch.from_numpy(shard.frames["h3-e0"][0]).permute(2, 0, 1).float() / 255
    assert torch.equal(batch["frames"][0, -1], current)  # left padding: the current frame is last
    assert (batch["frames"][0, :3] == 0).all()
    assert batch["actions"].tolist() == [0, 2]
    assert batch["instructions"] == ["find a chair"] * 2
    assert batch["instruction_ids"].shape[0] == 2 and batch["instruction_mask"].all()
    sampled = ActionDataset(MemoryReader(shard), max_history=8, memory_lengths=[1, 2], seed=3)
    assert all(len(sampled[i]["memory_frames"]) in (1, 2) for i in range(len(sampled)))


def test_missing_pose_is_a_clear_error(tok):
    shard = make_shard()
    shard.steps = [s for s in shard.steps if not (s["episode_id"] == "h3-e0" and s["frame_index"] == 1)]
    ds = CoordinateDataset(MemoryReader(shard), None)
    with pytest.raises(NavmemError, match="episode 'h3-e0' frame_index 1"):
        ds[0]
    shard.samples = [{k: v for k, v in s.items() if k != "memory_frames"} for s in shard.samples]
    with pytest.raises(NavmemError, match="memory_frames"):
        CoordinateDataset(MemoryReader(shard), None)


# ----------------------------------------------------------------------------------- the store
def test_reads_through_the_dataset_store(tmp_path, shard, tok):
    from navmem.data.store.dataset import open_dataset
    from navmem.data.store.manifest import finalise_dataset
    from navmem.data.store.write import write_shard

    write_shard(tmp_path, shard)
    finalise_dataset(tmp_path, [shard.scene_id], {"pipeline": "test", "config": {}, "scene_ids": [shard.scene_id]})
    stored = open_dataset(tmp_path)

    class Stub:  # navigator_frame_size only asks a navigator for its fixed frame size
        config = type("C", (), {"frame_size": None})()

    size = navigator_frame_size(Stub(), stored)
    from_store = CoordinateDataset(stored, size, memory_lengths=[2, 4], seed=9)
    in_memory = CoordinateDataset(MemoryReader(shard), (H, W), memory_lengths=[2, 4], seed=9)
    assert size == (H, W) and len(from_store) == len(in_memory)
    for i in range(len(in_memory)):
        a, b = from_store[i], in_memory[i]
        assert a["sample_id"] == b["sample_id"] and a["poses"] == b["poses"] and a["answer"] == b["answer"]
        assert torch.equal(a["frames"], b["frames"])
    actions = ActionDataset(stored, max_history=3)
    assert len(actions) == 24 and torch.equal(actions[5]["frames"], ActionDataset(MemoryReader(shard), 3)[5]["frames"])



def test_eval_only_samples_are_never_served(tok):
    """Composed (Stage 3) samples carry eval_only; both training datasets skip them unless asked."""
    shard = make_shard()
    marked = {s["sample_id"] for s in shard.samples if s["episode_id"] == "h3-e1"}
    for s in shard.samples:
        if s["sample_id"] in marked:
            s["extra_json"] = json.dumps({"eval_only": True})
    nav_ds = CoordinateDataset(MemoryReader(shard), frame_size=(H, W))
    act_ds = ActionDataset(MemoryReader(shard))
    served = {nav_ds[i]["sample_id"] for i in range(len(nav_ds))} | {act_ds[i]["sample_id"] for i in range(len(act_ds))}
    assert served and not served & marked
    assert len(nav_ds) == 4 and len(act_ds) == 12  # episode 0's samples only


def test_current_views_follow_the_memory_with_their_headings(tok):
    base = make_shard(5)
    eid = base.episodes[0]["episode_id"]
    row = next(s for s in base.samples if s["sample_id"] == f"{eid}-f4")
    views = [[4, 1.2], [9, 1.2 + math.pi / 2], [10, 1.2 + math.pi], [11, 1.2 + 1.5 * math.pi]]
    row["extra_json"] = json.dumps({"current_views": views})
    reader = MemoryReader(base)
    ds = CoordinateDataset(reader, frame_size=NAV_SIZE, splits=["train"], pipelines=["frontier"], current_views=True)
    index = next(i for i in range(len(ds)) if ds.table.row(i)["sample_id"] == row["sample_id"])
    item = ds[index]
    plain = CoordinateDataset(reader, frame_size=NAV_SIZE, splits=["train"], pipelines=["frontier"])[index]
    assert item["frame_keys"] == plain["frame_keys"] + [(eid, 9), (eid, 10), (eid, 11)]
    assert item["poses"][: len(plain["poses"])] == plain["poses"]
    position = plain["poses"][-1][0]  # the decision pose: the current (last memory) frame's
    assert item["poses"][len(plain["poses"]):] == [(position, h) for _, h in views[1:]]
    assert item["frames"].shape[0] == plain["frames"].shape[0] + 3
    assert reader.calls[-2] == (eid, [*[k for _, k in plain["frame_keys"]], 9, 10, 11])  # the views' own frames
    other = next(i for i in range(len(ds)) if ds.table.row(i)["sample_id"] == f"{eid}-f1")
    with pytest.raises(NavmemError, match="has no current views: generate the data with current_views=4"):
        ds[other]
