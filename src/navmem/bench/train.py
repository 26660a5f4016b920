"""astra training step on CPU: seconds per iteration and peak memory per (rate, memory), AstraNav-Memory's Tab. 3 shape.

Real training steps of the `astra-cpu` policy (`navmem.policies.astra.trainable.TrainableAstra`, the tiny
random Qwen2.5-VL and DINOv3 at the recipe's 400 x 352 frames): one sample per step whose memory
holds `--frames` frames, its prompt built by the recipe's own collator (pose text before every frame,
candidate frontiers listed, the answer labelled), then forward, backward and an AdamW step. Every
figure is the median of `--repeats` steps after one warm-up step; peak memory is the growth of the
process's peak resident set over the configuration (`navmem.bench.peak.PeakMemory`). One JSON line
per configuration, then a table.

    navmem bench train                                      # rates 4, 16, 64 x memories 50, 100, 200
    navmem bench train --rates 16 --frames 50 --repeats 3

The real-size counterpart (Qwen2.5-VL-3B, DINOv3-ViT-B/16, random weights) is `navmem bench gpu`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from typing import Any


def sample(frames: int, height: int, width: int, seed: int) -> dict[str, Any]:
    """A decision sample of `frames` memory frames (random pixels: the cost does not depend on them)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    poses = [((0.25 * k, 0.0, -0.1 * k), 0.05 * k) for k in range(frames)]
    return {
        "sample_id": f"bench_{frames}", "instruction": "find the white fabric sofa in the living room",
        "answer": "The next frontier is at <coordinate>3.25, -1.50</coordinate>.", "answer_kind": "frontier",
        "frames": torch.rand((frames, 3, height, width), generator=g), "poses": poses, "goal_image": False,
        "memory_frames": list(range(frames)), "frontiers": [(3.25, -1.5), (0.5, 2.0), (-4.0, 1.25)],
    }


def measure(rate: int, frames: int, repeats: int) -> dict[str, Any]:
    """Median seconds of a training iteration and peak memory growth for one configuration."""
    import torch

    from navmem.bench.peak import PeakMemory
    from navmem.policies.astra.processing import AstraCollator
    from navmem.policies.astra.trainable import TrainableAstra
    from navmem.train.recipes.astra_cpu import RECIPE

    # the random tiny tower, as the recorded tables: a bench runs on a fresh clone, where no pretrained one is
    config = replace(RECIPE.policy, rate=rate, backbone="")
    with PeakMemory(torch.device("cpu")) as peak:
        policy = TrainableAstra(config).train()
        collate = AstraCollator(policy.tokenizer, policy.tokens_per_frame())
        batch = collate([sample(frames, *config.frame_size, seed=rate)])
        opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
        times = []
        for k in range(repeats + 1):
            t = time.perf_counter()
            policy.loss(batch).backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
            if k:  # the first step warms up (allocations, kernels)
                times.append(time.perf_counter() - t)
        mb = peak.peak_mb()
    return {"rate": rate, "frames": frames, "frame_hw": list(config.frame_size),
            "tokens_per_frame": policy.tokens_per_frame(), "context_tokens": int(batch["input_ids"].shape[1]),
            "s_per_iter": statistics.median(times), "s_per_iter_min": min(times), "s_per_iter_max": max(times),
            "peak_mem_mb": mb, "repeats": repeats, "threads": torch.get_num_threads()}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `navmem bench train`."""
    parser.add_argument("--rates", type=int, nargs="+", default=[4, 16, 64], help="compression rates")
    parser.add_argument("--frames", type=int, nargs="+", default=[50, 100, 200], help="frames in the sample's memory")
    parser.add_argument("--repeats", type=int, default=3, help="timed steps per configuration (after one warm-up)")


def run(args: argparse.Namespace) -> int:
    """Measure every (rate, frames) configuration: a JSON line each, then the markdown table."""
    rows = []
    for rate in args.rates:
        for frames in args.frames:
            row = measure(rate, frames, args.repeats)
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("| rate | frames | tokens/frame | context tokens | s/iter | peak MiB |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r['rate']}x | {r['frames']} | {r['tokens_per_frame']} | {r['context_tokens']} | "
              f"{r['s_per_iter']:.2f} | {r['peak_mem_mb']:.0f} |")
    return 0
