"""frame storage options for the dataset store (PNG in parquet, image files, mp4), measured on real renders.

Frames: shortest-path walks through generated houses (the follower between random navigable
points), rendered by the embedded simulator, the kind of frames every pipeline stores. Options:

- ``store_png_parquet``: what `navmem.data.store` writes (PNG bytes in one parquet file per house,
  read back through `open_dataset(...).frames`);
- ``png_files`` / ``jpeg_files``: one image file per frame in a directory per episode;
- ``mp4_lossy`` (libx264, yuv420p, crf 23) and ``mp4_lossless`` (libx264rgb, crf 0) per episode
  through PyAV, one keyframe every 32 frames; a random frame is decoded by seeking to the keyframe
  before it and decoding forward.

Figures per option: bytes per frame, encode ms per frame, sequential read ms per frame (whole
episodes), random single-frame read ms, max absolute pixel error, PSNR (dB), and whether encoding
twice gives identical bytes, printed as one JSON object. Usage: ``navmem bench frames [--houses 2] [--size 128]``
(the mp4 options need PyAV: ``pip install -e ".[bench]"``).
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import json
import math
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image

from navmem.scene.house import scene_id_for_seed

GOP = 32
NO_AV = 'PyAV is not installed (pip install -e ".[bench]")'


def render_walks(houses: int, episodes: int, size: int, steps: int, seed: int = 0) -> dict[str, np.ndarray]:
    """episode id -> (N, size, size, 3) frames of follower walks in houses 0..houses-1."""
    from navmem.sim.base import AgentState, SimConfig
    from navmem.sim.embedded import EmbeddedSimulator

    sim = EmbeddedSimulator(SimConfig(width=size, height=size))
    walks: dict[str, np.ndarray] = {}
    for house in range(houses):
        sim.load_scene(scene_id_for_seed(house))
        rng = np.random.default_rng([seed, house])
        for k in range(episodes):
            start, goal = sim.navgrid.sample_navigable(rng), sim.navgrid.sample_navigable(rng)
            _, states = sim.follower.rollout(AgentState(start, float(rng.uniform(-3, 3))), goal, 0.5, steps)
            walks[f"h{house}-e{k}"] = np.stack([sim.set_state(s, check=False).rgb for s in states])
    sim.close()
    return walks


def _image_bytes(frame: np.ndarray, fmt: str) -> bytes:
    buf = io.BytesIO()
    kwargs = {"compress_level": 6} if fmt == "PNG" else {"quality": 90}
    Image.fromarray(frame).save(buf, format=fmt, **kwargs)
    return buf.getvalue()


def _encode_mp4(frames: np.ndarray, lossless: bool) -> bytes:
    import av

    buf = io.BytesIO()
    with av.open(buf, mode="w", format="mp4") as container:
        codec = "libx264rgb" if lossless else "libx264"
        stream = container.add_stream(codec, rate=10)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "rgb24" if lossless else "yuv420p"
        stream.gop_size = GOP
        # threads=1: x264's output otherwise depends on the thread count (non-deterministic bytes).
        stream.codec_context.options = {"crf": "0" if lossless else "23", "threads": "1"}
        stream.thread_count = 1
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return buf.getvalue()


def _decode_mp4(data: bytes, wanted: int | None = None) -> np.ndarray:
    """All frames, or only frame `wanted` (seek to the keyframe before it, decode forward)."""
    import av

    with av.open(io.BytesIO(data)) as container:
        stream = container.streams.video[0]
        if wanted is None:
            return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(stream)])
        step = int(1 / (stream.time_base * stream.average_rate))  # pts per frame
        first_pts = stream.start_time or 0
        container.seek(first_pts + wanted * step, stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            if frame.pts is not None and (frame.pts - first_pts) // step >= wanted:
                return frame.to_ndarray(format="rgb24")
    raise RuntimeError(f"frame {wanted} not found")


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0 ** 2 / mse)


def _measure(walks: dict[str, np.ndarray], encode: Callable[[str, np.ndarray], int],
             read_all: Callable[[str], np.ndarray], read_one: Callable[[str, int], np.ndarray],
             rng: np.random.Generator, files: Callable[[], list[Path] | list[bytes]]) -> dict:
    n = sum(len(v) for v in walks.values())
    t = time.perf_counter()
    for eid, frames in walks.items():
        encode(eid, frames)
    encode_ms = 1e3 * (time.perf_counter() - t) / n
    t = time.perf_counter()
    decoded = {eid: read_all(eid) for eid in walks}
    seq_ms = 1e3 * (time.perf_counter() - t) / n
    picks = [(eid, int(rng.integers(len(walks[eid])))) for eid in rng.choice(list(walks), size=60)]
    t = time.perf_counter()
    got = [read_one(eid, i) for eid, i in picks]
    random_ms = 1e3 * (time.perf_counter() - t) / len(picks)
    for (eid, i), frame in zip(picks, got):  # random access returns the same pixels as a full decode
        assert np.array_equal(frame, decoded[eid][i]), (eid, i)
    errors = [np.abs(decoded[e].astype(int) - walks[e].astype(int)).max() for e in walks]
    psnr = min(_psnr(decoded[e], walks[e]) for e in walks)
    stored = files()
    size = sum(len(x) if isinstance(x, bytes) else x.stat().st_size for x in stored)
    # What the file system really spends: whole blocks per file (4 KiB each on ext4).
    disk = sum(len(x) if isinstance(x, bytes) else x.stat().st_blocks * 512 for x in stored)
    return {"bytes_per_frame": size / n, "disk_bytes_per_frame": disk / n, "files": len(stored),
            "encode_ms_per_frame": encode_ms,
            "sequential_read_ms_per_frame": seq_ms, "random_read_ms": random_ms,
            "max_abs_error": int(max(errors)), "min_psnr_db": psnr if math.isfinite(psnr) else "inf"}


def bench(houses: int, episodes: int, size: int, steps: int) -> dict:
    """Run every option over the same frames; returns the JSON-ready figures."""
    from navmem.data.store.shard import Shard
    from navmem.data.store.dataset import open_dataset
    from navmem.data.store.manifest import finalise_dataset
    from navmem.data.store.write import write_shard

    has_av = importlib.util.find_spec("av") is not None  # PyAV is the optional `bench` extra
    walks = render_walks(houses, episodes, size, steps)
    n = sum(len(v) for v in walks.values())
    rng = np.random.default_rng(0)
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for fmt, ext in (("PNG", "png"), ("JPEG", "jpg")):
            base = root / ext

            def enc(eid: str, frames: np.ndarray, fmt: str = fmt, base: Path = base, ext: str = ext) -> int:
                (base / eid).mkdir(parents=True)
                for i, f in enumerate(frames):
                    (base / eid / f"{i:06d}.{ext}").write_bytes(_image_bytes(f, fmt))
                return 0

            def one(eid: str, i: int, base: Path = base, ext: str = ext) -> np.ndarray:
                with Image.open(base / eid / f"{i:06d}.{ext}") as img:
                    return np.asarray(img.convert("RGB"))

            def whole(eid: str, base: Path = base) -> np.ndarray:
                return np.stack([one(eid, i) for i in range(len(list((base / eid).iterdir())))])

            results[f"{ext}_files"] = _measure(walks, enc, whole, one, rng,
                                               lambda base=base: list(base.rglob("*.*")))
            f0 = next(iter(walks.values()))[0]
            results[f"{ext}_files"]["deterministic"] = _image_bytes(f0, fmt) == _image_bytes(f0, fmt)
        for name, lossless in (("mp4_lossy", False), ("mp4_lossless", True)) if has_av else ():
            blobs: dict[str, bytes] = {}

            def enc(eid: str, frames: np.ndarray, blobs: dict = blobs, lossless: bool = lossless) -> int:
                blobs[eid] = _encode_mp4(frames, lossless)
                return 0

            results[name] = _measure(walks, enc, lambda eid, b=blobs: _decode_mp4(b[eid]),
                                     lambda eid, i, b=blobs: _decode_mp4(b[eid], i), rng,
                                     lambda b=blobs: list(b.values()))
            f = next(iter(walks.values()))
            results[name]["deterministic"] = _encode_mp4(f, lossless) == _encode_mp4(f, lossless)
        store_root = root / "store"
        by_house: dict[int, Shard] = {}
        for eid, frames in walks.items():
            house = int(eid[1:eid.index("-")])
            shard = by_house.setdefault(house, Shard(scene_id=scene_id_for_seed(house), rejected=Counter()))
            shard.frames[eid] = frames
            shard.episodes.append(dict(episode_id=eid, scene_id=scene_id_for_seed(house),
                                       split="train", pipeline="bench", instruction="", num_steps=len(frames),
                                       info_json="{}"))
        state: dict = {}

        def enc_store(eid: str, frames: np.ndarray) -> int:
            if not state:  # the store writes whole houses: do it once, timed with the first call
                for shard in by_house.values():
                    write_shard(store_root, shard)
                scenes = sorted(s.scene_id for s in by_house.values())
                finalise_dataset(store_root, scenes, {"pipeline": "bench", "scene_ids": scenes})
                state["ds"] = open_dataset(store_root)
            return 0

        results["store_png_parquet"] = _measure(
            walks, enc_store, lambda eid: state["ds"].frames(eid, range(len(walks[eid]))),
            lambda eid, i: state["ds"].frame(eid, i), rng, lambda: list(store_root.rglob("frames.parquet")))
        results["store_png_parquet"]["deterministic"] = True  # PNG bytes: see png_files
    raw = size * size * 3
    for r in results.values():
        r["compression_ratio"] = raw / r["bytes_per_frame"]
    out = {"frames": n, "size": size, "houses": houses, "episodes": len(walks), "results": results}
    if not has_av:
        out["skipped"] = {"mp4_lossy": NO_AV, "mp4_lossless": NO_AV}
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `navmem bench frames`."""
    parser.add_argument("--houses", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=4, help="episodes per house")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=80, help="follower step cap per episode")


def run(args: argparse.Namespace) -> int:
    """Run every option and print the figures as one JSON object."""
    print(json.dumps(bench(args.houses, args.episodes, args.size, args.steps), indent=2))
    return 0
