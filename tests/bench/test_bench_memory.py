"""`navmem bench memory`: a tiny smoke run of the real code path (figures checked for shape and
bookkeeping against an independent count, never for speed)."""

from __future__ import annotations

import argparse
import json

import pytest

from navmem.bench import memory as bench
from navmem.policies.astra.prompt import frame_segment_ids, prompt_prefix_ids
from navmem.policies.astra.tiny import tiny_tokenizer

FIELDS = ("frames", "rate", "tokens_per_frame", "context_tokens", "prefill_s", "decision_s", "recompute_s",
          "peak_mem_mb", "fits")
SPREAD = ("prefill", "decision", "recompute", "append")


def _args(*extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    return parser.parse_args(
        ["--height", "192", "--width", "256", "--hidden", "64", "--layers", "2", "--answer-tokens", "3",
         "--repeats", "2", "--distinct-frames", "2", "--json", *extra]
    )


def test_help_line_is_the_docstring_head() -> None:
    assert bench.__doc__.splitlines()[0].startswith("memory efficiency")


def test_smoke_run_prints_one_json_line_per_cell(capsys) -> None:
    status = bench.run(_args("--frames", "3", "9", "--rates", "16", "4", "--max-context-tokens", "420"))
    lines = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    cells, summary = lines[:-1], lines[-1]
    assert summary["summary"] is True and status in (0, 1)
    assert [(c["frames"], c["rate"]) for c in cells] == [(3, 16), (9, 16), (3, 4), (9, 4)]
    tok = tiny_tokenizer()
    prefix = len(prompt_prefix_ids(tok, "Find the chair in the kitchen."))
    for c in cells:
        assert all(k in c for k in FIELDS)
        assert c["tokens_per_frame"] == {16: 4, 4: 12}[c["rate"]]  # 12x16 patches: 16x pads to 16x16 -> 2x2 merged, 4x -> 3x4
        segs = [len(frame_segment_ids(tok, ((0.25 * i, 0.0, -0.5 * i), 0.2618 * i), c["tokens_per_frame"]))
                for i in range(2)]
        assert c["context_tokens"] == prefix + sum(segs[i % 2] for i in range(c["frames"]))
        if c["fits"]:
            assert "why" not in c
            assert c["prefill_s"] > 0 and c["decision_s"] > 0 and c["recompute_s"] > 0 and c["peak_mem_mb"] >= 0
            # hidden 64 = eight 8-wide heads and one kv head: 2 layers x (K and V) x 8 x fp32 per token
            assert c["kv_cache_mb"] * 2**20 == pytest.approx(c["context_tokens"] * 2 * 2 * 1 * 8 * 4)
            assert "reused" in c["visual_tokens"]
            for name in SPREAD:  # every timed figure is a median with its spread beside it
                assert c[f"{name}_min_s"] <= c[f"{name}_s"] <= c[f"{name}_max_s"]
        else:
            assert "exceeds the budget of 420 tokens" in c["why"] and c["prefill_s"] is None
    assert [c["fits"] for c in cells] == [c["context_tokens"] + 3 + _query_len() <= 420 for c in cells]
    assert not all(c["fits"] for c in cells) and any(c["fits"] for c in cells)


def _query_len() -> int:
    from navmem.policies.astra.prompt import query_suffix_ids

    return len(query_suffix_ids(tiny_tokenizer()))


def test_lm_shape_keeps_3b_proportions() -> None:
    # Qwen2.5-VL-3B's published text config: hidden 2048, 16 heads, 2 key/value heads, MLP 11008.
    assert bench.lm_shape(2048) == (16, 2, 11008)
    heads, kv, mlp = bench.lm_shape(256)
    assert (heads, kv, mlp) == (8, 1, 1408)
    # KV numbers per token and layer relative to the hidden width: 2 * kv * head_dim / hidden, as in 3B.
    assert 2 * kv * (256 // heads) / 256 == 2 * 2 * 128 / 2048


def test_paired_ratios_are_interleaved_medians() -> None:
    args = _args("--max-context-tokens", "100000", "--layers", "1")
    rb = bench.RateBench(16, args, __import__("torch").device("cpu"))
    paired = bench.paired_ratios(rb, rounds=1)
    assert paired["rounds"] == 5  # at least five rounds whatever is asked
    for ratio, num, den in (("decision_500_over_50", "decision_500", "decision_50"),
                            ("recompute_over_decision_200", "recompute_200", "decision_200")):
        assert paired[f"{ratio}_min"] <= paired[ratio] <= paired[f"{ratio}_max"]
        # every round's ratio lies between the extreme ratios of the two series
        assert paired[f"{ratio}_min"] >= paired[f"{num}_min_s"] / paired[f"{den}_max_s"] * (1 - 1e-2)
        assert paired[f"{ratio}_max"] <= paired[f"{num}_max_s"] / paired[f"{den}_min_s"] * (1 + 1e-2)
    args.max_context_tokens = 1000
    assert bench.paired_ratios(rb, rounds=1) == {}  # 500 frames do not fit: no paired figures


def test_table_output_marks_cells_that_do_not_fit(capsys) -> None:
    args = _args("--frames", "2", "--rates", "16", "--max-context-tokens", "10")
    args.json = False
    bench.run(args)
    out = capsys.readouterr().out
    assert "exceeds the budget of 10 tokens" in out and "ratios:" in out
