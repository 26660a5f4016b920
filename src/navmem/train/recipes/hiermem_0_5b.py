"""`hiermem-0.5b`: Move-to-Anything's setting on LLaVA-OneVision-Qwen2-0.5B, for GPUs (see `hiermem_gpu`)."""

from navmem.train.recipes.hiermem_gpu import describe, gpu_recipe

RECIPE = gpu_recipe("0.5b")
__all__ = ["RECIPE", "describe"]
