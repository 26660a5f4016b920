"""astra at real size on a GPU: training step and decision cost vs memory length, AstraNav-Memory's Tab. 3 shape.

Architectures are the paper's — Qwen2.5-VL-3B and DINOv3-ViT-B/16 configurations with **random
weights** (nothing is downloaded) — with the 16x compression tokenizer (30 tokens per 720x640
frame). For memories of 50/100/200 frames it measures one full training step (forward, backward,
AdamW; bf16, gradient checkpointing on the language model) and its peak GPU memory; for 50/100/200/500
frames the seconds of one streaming decision (question + greedy answer on the KV cache) and of a
full recompute. One JSON line per measurement, a summary line last.

    navmem bench gpu              # needs CUDA; prints {"skipped": ...} without it
    navmem bench gpu --dry-run    # tiny configs on CPU: checks the code path

It stops starting new measurements after `--time-limit` seconds (default 420, so the whole run
stays under 8 minutes) and says which were skipped.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any


def emit(record: dict[str, Any]) -> None:
    """One JSON line, flushed (a run cut short still leaves its finished lines)."""
    print(json.dumps(record), flush=True)


def build(dry: bool, rate: int, device: Any, dtype: Any) -> Any:
    """The navigator: real-size random weights, or the tiny test configs for a dry run."""
    from navmem.policies.astra.tiny import tiny_navigator

    if dry:
        return tiny_navigator(rate=rate, seed=0).to(device=device, dtype=dtype)
    from navmem.policies.astra.architectures import real_size_navigator

    return real_size_navigator(rate, device=device, dtype=dtype)


class Prompt:
    """Synthetic token ids with the layout of `navmem.policies.astra.prompt` (no tokenizer needed)."""

    def __init__(self, nav: Any, tpf: int, seed: int = 0) -> None:
        """`tpf` image placeholders per frame; ordinary ids drawn from the low vocabulary."""
        import torch

        self.g = torch.Generator().manual_seed(seed)
        self.image = int(nav.image_token_id)
        cfg = nav.vlm.config
        self.vstart = int(getattr(cfg, "vision_start_token_id", self.image))
        self.vend = int(getattr(cfg, "vision_end_token_id", self.image))
        self.tpf = tpf
        # Qwen's special tokens sit at the top of its vocabulary, the tiny tokenizer's at 0..13 and ~480
        self.lo, self.hi = 20, min(400, int(cfg.get_text_config().vocab_size))

    def text(self, n: int) -> Any:
        """n ordinary token ids, (1, n)."""
        import torch

        return torch.randint(self.lo, self.hi, (1, n), generator=self.g)

    def segment(self) -> Any:
        """A (pose, frame) segment: ~20 pose tokens, vision start, placeholders, vision end, newline."""
        import torch

        pad = torch.full((1, self.tpf), self.image)
        return torch.cat([self.text(20), torch.tensor([[self.vstart]]), pad, torch.tensor([[self.vend]]), self.text(1)], 1)


def sync(device: Any) -> None:
    """Wait for queued GPU work (timings must include it)."""
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_reset(device: Any) -> None:
    """Start a new peak-memory window."""
    import torch

    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


def peak_gb(device: Any) -> float | None:
    """Peak allocated GPU memory of the window (GiB); None on CPU."""
    import torch

    return torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None


def train_step_cells(nav: Any, prompt: Prompt, frames: list[int], args: argparse.Namespace, device: Any, t0: float) -> None:
    """Time full training steps (forward + backward + AdamW) for each memory length."""
    import torch

    nav.configure_training("full")
    nav.train()
    # recent transformers renamed gradient_checkpointing_* to activation_checkpointing_*
    if hasattr(nav.vlm, "activation_checkpointing_enable"):
        nav.vlm.activation_checkpointing_enable(activation_checkpointing_kwargs={"use_reentrant": False})
        disable = nav.vlm.activation_checkpointing_disable
    else:
        nav.vlm.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
        disable = nav.vlm.gradient_checkpointing_disable
    params = [p for p in nav.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-5, foreach=device.type == "cuda")
    for n in frames:
        if time.perf_counter() - t0 > args.time_limit:
            emit({"kind": "train_step", "frames": n, "skipped": f"time limit {args.time_limit}s reached"})
            continue
        prefix, query, answer = prompt.text(100), prompt.text(60), prompt.text(16)
        ids = torch.cat([prefix, *[prompt.segment() for _ in range(n)], query, answer], 1).to(device)
        labels = torch.full_like(ids, -100)
        labels[:, -answer.shape[1]:] = ids[:, -answer.shape[1]:]
        pix = torch.rand(n, 3, args.height, args.width, generator=prompt.g).to(device=device, dtype=args.dtype_t)
        times: list[float] = []
        peak_reset(device)
        try:
            for step in range(args.steps + 1):  # the first step warms up (allocator, kernels)
                sync(device)
                s = time.perf_counter()
                loss = nav(ids, pix, labels=labels).loss
                loss.backward()
                opt.step()
                opt.zero_grad(set_to_none=True)
                sync(device)
                if step:
                    times.append(time.perf_counter() - s)
            emit({"kind": "train_step", "frames": n, "rate": nav.rate, "tokens": int(ids.shape[1]),
                  "step_s": statistics.median(times), "peak_mem_gb": peak_gb(device), "loss": loss.detach().item()})
        except torch.OutOfMemoryError as exc:
            emit({"kind": "train_step", "frames": n, "fits": False, "why": f"out of memory: {str(exc)[:120]}"})
        opt.zero_grad(set_to_none=True)
    disable()
    nav.eval()
    del opt


def decision_cells(nav: Any, prompt: Prompt, frames: list[int], args: argparse.Namespace, device: Any, t0: float) -> None:
    """Streaming decision vs full recompute at each memory length."""
    import torch

    from navmem.policies.astra.memory import StreamingMemory

    nav.configure_training("frozen")
    mem = StreamingMemory(nav, max_frames=None)
    prefix = mem.embed(prompt.text(100))
    with torch.no_grad():
        segs = [mem.embed(prompt.segment(), torch.rand(1, 3, args.height, args.width, generator=prompt.g)) for _ in range(4)]
    query = prompt.text(60)
    for n in frames:
        if time.perf_counter() - t0 > args.time_limit:
            emit({"kind": "decision", "frames": n, "skipped": f"time limit {args.time_limit}s reached"})
            continue
        peak_reset(device)
        try:
            sync(device)
            s = time.perf_counter()
            mem.load(prefix, [segs[i % len(segs)] for i in range(n)])
            sync(device)
            prefill = time.perf_counter() - s
            times = []
            for _ in range(args.repeats + 1):
                s = time.perf_counter()
                mem.decide(query, max_new_tokens=args.answer_tokens)
                sync(device)
                times.append(time.perf_counter() - s)
            s = time.perf_counter()
            mem.rebuild()
            mem.decide(query, max_new_tokens=args.answer_tokens)
            sync(device)
            recompute = time.perf_counter() - s
            emit({"kind": "decision", "frames": n, "rate": nav.rate, "context_tokens": mem.context_tokens,
                  "prefill_s": prefill, "decision_s": min(times[1:]), "recompute_s": recompute,
                  "peak_mem_gb": peak_gb(device), "visual_tokens": "4 real frames cycled"})
        except torch.OutOfMemoryError as exc:
            emit({"kind": "decision", "frames": n, "fits": False, "why": f"out of memory: {str(exc)[:120]}"})
        mem.load(prefix, [])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `navmem bench gpu`."""
    parser.add_argument("--dry-run", action="store_true", help="tiny configs on CPU, small frames")
    parser.add_argument("--rate", type=int, default=16)
    parser.add_argument("--train-frames", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--decision-frames", type=int, nargs="+", default=[50, 100, 200, 500])
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--steps", type=int, default=2, help="timed training steps per length (after one warm-up)")
    parser.add_argument("--repeats", type=int, default=3, help="timed decisions per length (after one warm-up)")
    parser.add_argument("--answer-tokens", type=int, default=16)
    parser.add_argument("--time-limit", type=float, default=420.0, help="start no new measurement after this (s)")


def run(args: argparse.Namespace) -> int:
    """Run the GPU measurements (or the CPU dry run); 0 on success or a clean skip."""
    import torch

    if args.dry_run:
        device, args.dtype_t = torch.device("cpu"), torch.float32
        args.height, args.width = 192, 256
        args.train_frames, args.decision_frames = [2, 4], [2, 4, 8]
        args.steps, args.repeats = 1, 1
    elif not torch.cuda.is_available():
        emit({"skipped": "no CUDA device (use --dry-run to check the code path on CPU)"})
        return 0
    else:
        device, args.dtype_t = torch.device("cuda"), torch.bfloat16
    t0 = time.perf_counter()
    nav = build(args.dry_run, args.rate, device, args.dtype_t)
    tpf = nav.tokens_per_frame(args.height, args.width)
    emit({"kind": "setup", "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
          "dry_run": args.dry_run, "rate": args.rate, "tokens_per_frame": tpf, "frame": [args.height, args.width],
          "params_b": sum(p.numel() for p in nav.parameters()) / 1e9, "build_s": time.perf_counter() - t0})
    prompt = Prompt(nav, tpf)
    decision_cells(nav, prompt, args.decision_frames, args, device, t0)
    train_step_cells(nav, prompt, args.train_frames, args, device, t0)
    emit({"kind": "summary", "total_s": time.perf_counter() - t0})
    return 0
