"""`hiermem-7b`: Move-to-Anything's setting on LLaVA-OneVision-Qwen2-7B, for GPUs (see `hiermem_gpu`)."""

from navmem.train.recipes.hiermem_gpu import describe, gpu_recipe

RECIPE = gpu_recipe("7b")
__all__ = ["RECIPE", "describe"]
