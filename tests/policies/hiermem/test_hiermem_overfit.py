"""Issue 9's first acceptance item: the tiny hierarchical-memory policy overfits a 32-sample batch."""

from __future__ import annotations

import numpy as np
import torch

from navmem.policies.hiermem.configuration import HierMemConfig
from navmem.policies.hiermem.tiny import tiny_policy


def test_a_32_sample_batch_is_overfit_below_0_05_within_300_steps(frames) -> None:
    torch.manual_seed(0)
    config = HierMemConfig(window=2, long_term=3, frame_size=32, train_vision_tower=True)
    policy = tiny_policy(config, seed=0).train()
    labels = np.random.default_rng(0).integers(0, 4, size=32)
    # four episodes of eight steps: each sample sees its episode's frames up to its step
    samples = []
    for episode in range(4):
        fr = frames(8, seed=episode)
        for step in range(8):
            samples.append({"frames": fr[: step + 1], "instruction": f"move to the thing {episode}",
                            "action": int(labels[len(samples)]), "frame_ids": [(f"e{episode}", i) for i in range(step + 1)]})
    batch = policy.processor.collate(samples)
    opt = torch.optim.AdamW(policy.parameter_groups(1e-3), weight_decay=0.0)
    losses = []
    for _ in range(300):
        loss = policy.loss(batch)
        losses.append(float(loss.detach()))
        if losses[-1] < 0.05:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert losses[-1] < 0.05, f"loss {losses[-1]:.3f} after {len(losses)} steps (first {losses[0]:.3f})"
    # the labels are random, so only memorising the inputs can explain the fit
    assert losses[0] > 1.0
