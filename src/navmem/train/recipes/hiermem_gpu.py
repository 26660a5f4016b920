"""Move-to-Anything's setting for GPUs (`hiermem-7b`, `hiermem-0.5b`), and what hardware it needs, from a meta-device build.

Move-to-Anything (§4.2) fine-tunes LLaVA-Video-7B (LLaVA-OneVision's architecture:
SigLIP-so400m + projector + Qwen2) with the SigLIP tower frozen, Adam at lr 3e-5, a short-term
window of W = 8 frames and M = 1568 long-term slots (read as slots: `HierMemConfig`'s default), at
384² (196 tokens a frame). The recipes need a stock LLaVA-OneVision directory at ``policy.base``
(no weights can be downloaded here) and are meant for `accelerate launch` on GPUs; they are not run
in this repository's tests.

`resources(recipe)` estimates the GPUs and memory from the published architecture built on the
meta device (`navmem.policies.hiermem.architectures`): parameters by part, the trained ones (all but
the frozen tower), the training state at 16 bytes per trained parameter (bf16 weight and gradient,
fp32 master weight, two fp32 Adam moments) plus 2 bytes per frozen one, and the activations of one
sample's sequence with gradient checkpointing. `describe(recipe)` prints it for
``navmem train hiermem-7b --show-config``.
"""

from __future__ import annotations

import math
from typing import Any

from navmem.policies.hiermem.trainable import POLICY_NAME, HierMemTrainConfig, TrainableHierMem
from navmem.train.config import TrainConfig
from navmem.train.recipe import Recipe
from navmem.train.recipes.hiermem_cpu import build_data, evaluate
from navmem.train.recipes.hiermem_data import HierMemDataConfig

GPU_MEMORY_GIB = 80.0  # an 80 GB A100 / H100
USABLE = 0.85  # of it, after the CUDA context, the allocator's fragmentation and the data
TEXT_TOKENS = 96  # system prompt, task, instruction and question, about


def gpu_recipe(size: str) -> Recipe:
    """`hiermem-<size>`: Move-to-Anything's setting on LLaVA-OneVision-Qwen2-<size> (module doc)."""
    policy = HierMemTrainConfig(base=f"models/llava-onevision-qwen2-{size}-ov-hf", window=8, long_term=1568,
                                long_term_unit="slots", train_vision_tower=False, image_size=384)
    data = HierMemDataConfig(houses="0:1000", episodes_per_house=8, render_size=384, noisy_rollouts=0,
                             chunk=8, eval_houses="0:100", eval_per_house=10)
    train = TrainConfig(steps=10000, batch_size=8, lr=3e-5, weight_decay=0.0, beta1=0.9, beta2=0.999,
                        warmup_steps=300, min_lr_ratio=0.0, clip_norm=1.0, precision="auto",
                        gradient_checkpointing=True, checkpoint_every=500, keep_checkpoints=3, eval_every=500,
                        eval_batches=8)
    return Recipe(name=f"hiermem-{size}", summary=summary(size), policy_name=POLICY_NAME,
                  build_policy=TrainableHierMem, policy=policy, build_data=build_data, data=data, train=train,
                  evaluate=evaluate)


def summary(size: str) -> str:
    """The recipe's one line."""
    return (f"Move-to-Anything's setting on LLaVA-OneVision-Qwen2-{size} (frozen SigLIP, Adam 3e-5, W=8, M=1568); "
            "GPUs, needs policy.base")


def resources(recipe: Recipe) -> dict[str, Any]:
    """Parameters, training memory and the number of 80 GB GPUs the recipe needs (module doc)."""
    from navmem.policies.hiermem.architectures import build_on_meta, parameter_counts

    size = recipe.name.removeprefix("hiermem-")
    hier = recipe.policy.hiermem(384)
    model, extra = build_on_meta(size, hier)
    counts = parameter_counts(model)
    text = model.config.text_config
    frozen = 0 if recipe.policy.tower_trains else counts["vision_tower"]
    total = counts["total"] + extra
    trained = total - frozen
    state = trained * 16 + frozen * 2
    # one sample's sequence: (W + 1) frames of 196 tokens + newline, M slots, the text
    seq = (hier.window + 1) * 196 + 1 + hier.num_slots * hier.slot_tokens + TEXT_TOKENS
    hidden, layers, inter = int(text.hidden_size), int(text.num_hidden_layers), int(text.intermediate_size)
    # checkpointed layer inputs (bf16), plus one layer recomputed in full (attention + MLP, ~ 10 h + 3 i per token)
    act_per_sample = seq * (layers * hidden * 2 + (10 * hidden + 3 * inter) * 2)
    micro = max(1, recipe.train.batch_size // 8)  # per GPU, at 8 GPUs
    act = act_per_sample * micro
    budget = GPU_MEMORY_GIB * USABLE * 2**30 - act
    gpus_sharded = max(1, math.ceil(state / budget))  # FSDP / ZeRO-3: the state split over the GPUs
    return {
        "model": f"LLaVA-OneVision-Qwen2-{size}",
        "parameters": int(total),
        "parameters_by_part": {k: int(v) for k, v in counts.items() if k != "total"} | {"memory": int(extra)},
        "trained_parameters": int(trained),
        "frozen_parameters": int(frozen),
        "optimizer_state_gib": trained * 16 / 2**30,
        "training_state_gib": state / 2**30,
        "sequence_tokens": int(seq),
        "activations_gib_per_sample": act_per_sample / 2**30,
        "fits_one_gpu_without_sharding": bool(state + act <= GPU_MEMORY_GIB * USABLE * 2**30),
        "gpus": int(gpus_sharded),
        "gpu_memory_gib": GPU_MEMORY_GIB,
    }


def describe(recipe: Recipe) -> str:
    """The estimate as a few lines, for `navmem train RECIPE --show-config`."""
    r = resources(recipe)
    lines = [
        f"{r['model']}: {r['parameters'] / 1e9:.2f}B parameters, {r['trained_parameters'] / 1e9:.2f}B trained "
        f"(SigLIP frozen: {r['frozen_parameters'] / 1e6:.0f}M)",
        f"training state {r['training_state_gib']:.1f} GiB (16 B per trained parameter: bf16 weight + grad, "
        "fp32 master, Adam moments; 2 B per frozen one)",
        f"sequence {r['sequence_tokens']} tokens a sample; activations with gradient checkpointing "
        f"~{r['activations_gib_per_sample']:.2f} GiB a sample",
        f"needs >= {r['gpus']} x {r['gpu_memory_gib']:.0f} GB GPUs with sharded states (FSDP/ZeRO-3)"
        + ("; fits one GPU with DDP" if r["fits_one_gpu_without_sharding"] else
           "; plain DDP (one full copy per GPU) does not fit: shard, or train.lora_rank > 0"),
    ]
    return "\n".join(lines)
