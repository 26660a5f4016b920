"""Our visual path against stock Qwen2.5-VL: same tokens, same positions, same logits."""

from __future__ import annotations

import numpy as np
import torch
from transformers import Qwen2VLImageProcessor

from navmem.policies.astra.kv_cache import new_cache
from navmem.policies.astra.vision import merge_order, run_vision_tower
from navmem.policies.astra.prompt import DEFAULT_QUESTION, DEFAULT_SYSTEM, build_navigation_prompt, format_pose
from navmem.policies.astra.prompt import frame_segment_ids, prompt_prefix_ids, query_suffix_ids

INSTRUCTION = "find the chair in the kitchen"
POSES = [((1.0, 0.0, -2.0), 0.3), ((1.5, 0.0, -2.5), 0.6)]


def _images(h: int, w: int) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for _ in POSES]


def _stock_inputs(tok, nav, images):
    """The prompt through Qwen's chat-template layout and Qwen's own image processor."""
    content = [{"type": "text", "text": f"Instruction: {INSTRUCTION}\n{format_pose(*POSES[0])}"}, {"type": "image"}]
    content += [{"type": "text", "text": "\n" + format_pose(*POSES[1])}, {"type": "image"}]
    content += [{"type": "text", "text": "\n" + DEFAULT_QUESTION}]
    messages = [{"role": "system", "content": DEFAULT_SYSTEM}, {"role": "user", "content": content}]
    text = tok.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    pix = Qwen2VLImageProcessor()(images=images, return_tensors="pt")
    # What Qwen2_5_VLProcessor does with the text: one <|image_pad|> per merged token of each image.
    parts = text.split("<|image_pad|>")
    counts = [int(g.prod()) // 4 for g in pix["image_grid_thw"]]
    text = parts[0] + "".join("<|image_pad|>" * k + rest for k, rest in zip(counts, parts[1:]))
    ids = tok(text, add_special_tokens=False, return_tensors="pt").input_ids
    mm = (ids == nav.image_token_id).int()
    return ids, pix["pixel_values"], pix["image_grid_thw"], mm


def _frames(images) -> torch.Tensor:
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0


def test_rate1_logits_match_stock_qwen(tok, navigator):
    """224x168 frames: a 16x12 patch grid spans several 8x8 attention windows, two images per prompt."""
    nav = navigator(1)
    images = _images(224, 168)
    ids, pixel_values, grid_thw, mm = _stock_inputs(tok, nav, images)
    prompt = build_navigation_prompt(tok, INSTRUCTION, POSES, nav.tokens_per_frame(224, 168))
    assert torch.equal(prompt.input_ids, ids[0])
    with torch.no_grad():
        stock = nav.vlm(input_ids=ids, pixel_values=pixel_values, image_grid_thw=grid_thw, mm_token_type_ids=mm)
        ours = nav(prompt.input_ids[None], _frames(images))
    assert ours.logits.shape == stock.logits.shape
    assert (ours.logits - stock.logits).abs().max().item() < 1e-5


def test_positions_match_get_rope_index(tok, navigator):
    nav = navigator(1)
    images = _images(224, 168)
    ids, _, grid_thw, mm = _stock_inputs(tok, nav, images)
    expected, _ = nav.vlm.model.get_rope_index(ids, mm_token_type_ids=mm, image_grid_thw=grid_thw)
    with torch.no_grad():
        _, pos, nxt = nav.segment_embeddings(ids[0], _frames(images), 0)
    assert torch.equal(pos, expected)
    assert nxt == int(expected.max()) + 1


def test_segment_wise_kv_cache_matches_whole_prompt(tok, navigator):
    """Prefix, each (pose, frame) and the suffix appended through a KV cache give the stock logits."""
    nav = navigator(1)
    images = _images(224, 168)
    ids, pixel_values, grid_thw, mm = _stock_inputs(tok, nav, images)
    frames = _frames(images)
    t = nav.tokens_per_frame(224, 168)
    segments = [(prompt_prefix_ids(tok, INSTRUCTION), None)]
    segments += [(frame_segment_ids(tok, pose, t), frames[i : i + 1]) for i, pose in enumerate(POSES)]
    segments += [(query_suffix_ids(tok), None)]
    cache, pos, logits = new_cache(nav.lm_layers[0]), 0, []
    with torch.no_grad():
        for seg_ids, seg_frames in segments:
            emb, pids, pos = nav.segment_embeddings(torch.tensor(seg_ids), seg_frames, pos)
            logits.append(nav.lm_logits(emb, pids, cache=cache, keep=emb.shape[1])[None])
        stock = nav.vlm(input_ids=ids, pixel_values=pixel_values, image_grid_thw=grid_thw, mm_token_type_ids=mm)
    assert (torch.cat(logits, 1) - stock.logits).abs().max().item() < 1e-5


def test_vision_tower_matches_stock_for_injected_grid(navigator):
    """A compressed grid through `run_vision_tower` equals Qwen's own tower fed that grid as its
    patch embedding (stock forward, identity patch embed), for two frames at once."""
    nav = navigator(16)
    visual = nav.vlm.model.visual
    gen = torch.Generator().manual_seed(3)
    grid = torch.randn(2, visual.config.hidden_size, 12, 10, generator=gen)
    tokens = merge_order(grid)
    ours = run_vision_tower(visual, tokens, (12, 10))
    saved = visual.patch_embed
    try:
        visual.patch_embed = torch.nn.Identity()
        grid_thw = torch.tensor([[1, 12, 10], [1, 12, 10]])
        with torch.no_grad():
            stock = visual(tokens.reshape(-1, tokens.shape[-1]), grid_thw=grid_thw).pooler_output
    finally:
        visual.patch_embed = saved
    assert ours.shape == (2 * 30, nav.vlm.config.text_config.hidden_size)
    assert (ours - stock).abs().max().item() < 1e-5
