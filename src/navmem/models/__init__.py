"""Models: backbones, the compressed-memory Qwen2.5-VL navigator, prompts, tiny test configs."""
