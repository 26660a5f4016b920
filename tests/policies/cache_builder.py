"""A tiny feature-cache build, shared by the cache tests and run as a script for the kill -9 test.

`python cache_builder.py ROOT [SLEEP]` builds the cache of `SPEC` under ROOT from a seeded tiny DINOv3
tower on seeded random frames, sleeping SLEEP seconds per batch so that a test can kill it mid-build.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

SIZE = 32  # px: 2x2 patches of 16
EPISODES = [(f"ep{i:02d}", list(range(30))) for i in range(10)]  # 300 frames
SHARD, BATCH = 64, 8


def tower():
    """A seeded tiny DINOv3 tower (patch 16, 2 registers)."""
    from transformers import DINOv3ViTConfig

    from navmem.policies.backbone import VisionBackbone

    config = DINOv3ViTConfig(patch_size=16, hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                             num_attention_heads=2, num_register_tokens=2, image_size=SIZE)
    return VisionBackbone.from_config(config, seed=3)


def frames_of(episode_id: str, frames: list[int]) -> np.ndarray:
    """Frames that depend only on (episode, frame): the same pixels in every process."""
    return np.stack([np.random.default_rng([int(episode_id[2:]), f]).integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)
                     for f in frames])


def spec(sha: str = "a" * 64):
    """The spec of the tiny tower's patch grids."""
    from navmem.policies.feature_cache import FeatureSpec

    return FeatureSpec(backbone_sha256=sha, encoder="test/dinov3 patch grid", frame_size=(SIZE, SIZE),
                       shape=(16, 2, 2))


def encoder(backbone, sleep: float = 0.0):
    """`encode` for the cache: uint8 frames -> the tower's patch grids."""
    from navmem.policies.backbone import frames_to_tensor

    def encode(frames: np.ndarray):
        if sleep:
            time.sleep(sleep)
        return backbone(frames_to_tensor(frames))

    return encode


def build(root: Path, sleep: float = 0.0, episodes=EPISODES, **kwargs):
    """Build (or open, or resume) the tiny cache under `root`."""
    from navmem.policies.feature_cache import build_feature_cache

    return build_feature_cache(root, spec(), episodes, frames_of, encoder(tower(), sleep), batch=BATCH,
                               shard_frames=SHARD, progress=False, **kwargs)


if __name__ == "__main__":
    build(Path(sys.argv[1]), float(sys.argv[2]) if len(sys.argv) > 2 else 0.0)
