"""`astra-3b`: AstraNav-Memory's training setting, for GPUs: Qwen2.5-VL-3B with a frozen DINOv3-ViT-B/16 and the 16x compressor.

AstraNav-Memory (§4, "Implementation details") trains the compression tokenizer and the language model
(Qwen's own vision blocks are replaced by the frozen DINOv3 features and stay as released) at lr 1e-5
with a 5% warm-up for 2 epochs over the mixed frontier + lifelong data, at 720 x 640 frames (30
tokens a frame at 16x). Here: ``train.epochs=2``, ``train.warmup_ratio=0.05`` (resolved to steps
once the data is built), bf16 where the GPU has it, gradient checkpointing on the language model,
AdamW without weight decay; the data as `astra-cpu` builds it, on 1000 train houses, at the paper's
frame size, memories of up to 100 frames banked every 4 steps, and the released code's four views
90 degrees apart at each decision pose (``data.current_views=4``). ``policy.vlm`` and ``policy.backbone``
name the released weights (hub ids or local directories; nothing is downloaded on these machines),
and the recipe is meant for ``accelerate launch`` on GPUs; the tests build it, they do not run it.

`describe(recipe)` (``navmem train astra-3b --show-config``) estimates the memory from the published
architecture built on the meta device (`navmem.policies.astra.architectures`): parameters by part, the
trained ones, the training state at 16 bytes per trained parameter (bf16 weight and gradient, fp32
master weight, two fp32 Adam moments) plus 2 per frozen one, and one sample's activations.
"""

from __future__ import annotations

import math
from typing import Any

from navmem.policies.astra.configuration import DEFAULT_BACKBONE_ID
from navmem.policies.astra.trainable import POLICY_NAME, AstraTrainConfig, TrainableAstra
from navmem.train.config import TrainConfig
from navmem.train.recipe import Recipe
from navmem.train.recipes.astra_cpu import AstraDataConfig, build_data, evaluate

GPU_MEMORY_GIB = 80.0
USABLE = 0.85  # of it, after the CUDA context, fragmentation and the data
POSE_TOKENS = 20  # "<pose x, y, heading>" text before each frame, about
TEXT_TOKENS = 160  # system prompt, instruction, frontier list, question and answer, about

RECIPE = Recipe(
    name="astra-3b",
    summary="AstraNav-Memory's setting: Qwen2.5-VL-3B + frozen DINOv3-ViT-B/16, 16x, 720x640, lr 1e-5, 2 epochs; GPUs",
    policy_name=POLICY_NAME,
    build_policy=TrainableAstra,
    policy=AstraTrainConfig(base="stock", rate=16, frame_height=720, frame_width=640, lm_training="full",
                            train_vision=False, backbone=DEFAULT_BACKBONE_ID),
    build_data=build_data,
    data=AstraDataConfig(houses="0:1000", frontier_episodes_per_house=8, lifelong_houses="0:500",
                         lifelong_episodes_per_house=2, memory=100, current_views=4, workers=8, eval_houses="0:500",
                         eval_per_house=2, eval_workers=4),
    train=TrainConfig(steps=1, epochs=2.0, warmup_ratio=0.05, batch_size=8, lr=1e-5, weight_decay=0.0,
                      min_lr_ratio=0.0, clip_norm=1.0, precision="auto", gradient_checkpointing=True,
                      checkpoint_every=500, keep_checkpoints=3, eval_every=500, eval_batches=8),
    evaluate=evaluate,
)


def resources(recipe: Recipe) -> dict[str, Any]:
    """Parameters, training memory and the number of 80 GB GPUs the recipe needs (module doc)."""
    from navmem.policies.astra.architectures import parameter_counts, real_size_navigator
    from navmem.policies.astra.vision import tokens_per_frame

    policy: AstraTrainConfig = recipe.policy
    nav = real_size_navigator(policy.rate, device="meta", frame_size=policy.frame_size)
    nav.configure_training(policy.lm_training, policy.train_vision)
    counts = parameter_counts(nav)
    trained = sum(p.numel() for p in nav.parameters() if p.requires_grad)
    frozen = counts["total"] - trained
    state = trained * 16 + frozen * 2
    tpf = int(tokens_per_frame(policy.frame_height, policy.frame_width, policy.rate))
    seq = recipe.data.memory * (tpf + POSE_TOKENS) + TEXT_TOKENS
    text = nav.vlm.config.text_config
    hidden, layers, inter = int(text.hidden_size), int(text.num_hidden_layers), int(text.intermediate_size)
    # checkpointed layer inputs (bf16) plus one layer recomputed in full; the frozen towers run without grad
    act_per_sample = seq * (layers * hidden * 2 + (10 * hidden + 3 * inter) * 2)
    items = recipe.data.chunk * max(1, recipe.train.batch_size // 8)  # decisions per GPU at 8 GPUs
    budget = GPU_MEMORY_GIB * USABLE * 2**30 - act_per_sample * items
    return {
        "model": "Qwen2.5-VL-3B + DINOv3-ViT-B/16",
        "parameters": int(counts["total"]),
        "parameters_by_part": {k: int(v) for k, v in counts.items() if k != "total"},
        "trained_parameters": int(trained),
        "frozen_parameters": int(frozen),
        "training_state_gib": state / 2**30,
        "tokens_per_frame": tpf,
        "sequence_tokens": int(seq),
        "activations_gib_per_sample": act_per_sample / 2**30,
        "fits_one_gpu_without_sharding": bool(budget >= state),
        "gpus": int(max(1, math.ceil(state / max(budget, 1.0)))),
        "gpu_memory_gib": GPU_MEMORY_GIB,
    }


def describe(recipe: Recipe) -> str:
    """The estimate as a few lines, for `navmem train astra-3b --show-config`."""
    r = resources(recipe)
    parts = ", ".join(f"{k} {v / 1e6:.0f}M" for k, v in r["parameters_by_part"].items())
    return "\n".join([
        f"{r['model']}: {r['parameters'] / 1e9:.2f}B parameters ({parts}), {r['trained_parameters'] / 1e9:.2f}B trained",
        f"training state {r['training_state_gib']:.1f} GiB (16 B per trained parameter: bf16 weight + grad, fp32 "
        "master, Adam moments; 2 B per frozen one)",
        f"{r['tokens_per_frame']} tokens a frame; {r['sequence_tokens']} tokens a sample at the recipe's memory; "
        f"activations with gradient checkpointing ~{r['activations_gib_per_sample']:.2f} GiB a sample",
        f"needs >= {r['gpus']} x {r['gpu_memory_gib']:.0f} GB GPUs with sharded states (FSDP/ZeRO-3)"
        + ("; fits one GPU with DDP" if r["fits_one_gpu_without_sharding"] else
           "; plain DDP (one full copy per GPU) does not fit: shard, or policy.lm_training=lora"),
    ])
