"""memory efficiency: context tokens, prefill, streaming decision vs full recompute, peak memory per (frames, rate).

The shape of AstraNav-Memory's Tab. 3 / Tab. 4: memories of 50, 100, 200 and 500 frames
of 720×640 at compression rates 1×, 4×, 16×, 64×. For every cell it reports

- `tokens_per_frame` (the navigator's own count: 598 / 120 / 30 / 9 at 720×640) and `context_tokens`
  (the whole memory: prompt prefix + one (pose, frame) segment per frame);
- `prefill_s`: building the KV cache of the memory in one pass;
- `decision_s`: one streaming decision on that cache (append the question, greedily generate
  `--answer-tokens` tokens, crop back);
- `recompute_s`: the same decision by a memory-less agent (re-prefill everything, then decide);
- `append_s`: adding one more real frame to the streaming memory (backbone + compressor + LM);
- `peak_mem_mb`: peak memory growth of the cell, measured by `navmem.bench.peak.PeakMemory` (the
  process's peak resident set on CPU, the allocator's statistics on CUDA);
- `kv_cache_mb`: the exact bytes of the memory's key/value tensors.

Every timed figure is the median of at least five runs (`--repeats`), with `*_min_s` and `*_max_s`
beside it in the JSON line (see `navmem.bench.timing`).

The summary line checks the acceptance ratios at 16x (30 tokens per frame): a decision at 500
frames costs at most 3x one at 50, a full recompute at 200 frames costs at least 10x a decision.
When the grid holds 50, 200 and 500 frames at 16x these are timed interleaved in one process
(`paired_ratios`: per-round ratios, their median quoted), not read off cells measured minutes apart.

A cell whose memory plus question and answer exceeds `--max-context-tokens` (or, when measured,
`--max-mem-mb`) is marked `fits: false` with `why` (AstraNav-Memory's "-"). To keep the CPU run short the
visual tokens are computed for `--distinct-frames` real random frames per rate and those segments
are cycled to fill the memory (attention cost does not depend on what the tokens hold); every
line says so in `visual_tokens`. The model is a small random Qwen2.5-VL (hidden 256, 4 layers, the
proportions of the 3B model: see `lm_shape`) with a tiny DINOv3 backbone, from `navmem.policies.astra.tiny`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import asdict, dataclass, field
from typing import Any

from navmem.bench.peak import PeakMemory
from navmem.bench.timing import MIN_REPEATS, Timing, interleaved, paired_ratio, repeat, synchronizer, time_once

FRAMES = (50, 100, 200, 500)
RATES = (1, 4, 16, 64)
QUICK_FRAMES = (50, 200, 500)
QUICK_RATES = (16,)


@dataclass
class Cell:
    """One (frames, rate) measurement; times in seconds, memory in MiB."""

    frames: int
    rate: int
    tokens_per_frame: int
    context_tokens: int
    fits: bool
    why: str | None = None
    prefill_s: float | None = None
    decision_s: float | None = None
    recompute_s: float | None = None
    append_s: float | None = None
    encode_s: float | None = None
    peak_mem_mb: float | None = None
    kv_cache_mb: float | None = None
    visual_tokens: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, Timing] = field(default_factory=dict)

    def record(self, name: str, timing: Timing) -> None:
        """Keep `timing` and set the `{name}_s` field to its median."""
        self.timings[name] = timing
        setattr(self, f"{name}_s", timing.median)

    def json_line(self) -> dict[str, Any]:
        """The cell as one JSON object: medians, their min/max, then the extra figures."""
        line = {k: v for k, v in asdict(self).items() if k not in ("extra", "timings")}
        for name, timing in self.timings.items():
            line |= timing.fields(name)
        line |= self.extra
        if line["why"] is None:
            del line["why"]
        return line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `navmem bench memory`."""
    parser.add_argument("--frames", type=int, nargs="+", default=None, help=f"memory lengths (default {FRAMES})")
    parser.add_argument("--rates", type=int, nargs="+", default=None, help=f"compression rates (default {RATES})")
    parser.add_argument("--height", type=int, default=720, help="frame height (AstraNav-Memory: 720)")
    parser.add_argument("--width", type=int, default=640, help="frame width (AstraNav-Memory: 640)")
    parser.add_argument("--hidden", type=int, default=256, help="language-model hidden size")
    parser.add_argument("--layers", type=int, default=4, help="language-model layers")
    parser.add_argument("--kv-heads", type=int, default=None, help="key/value heads (default: heads / 8, as 3B)")
    parser.add_argument("--max-context-tokens", type=int, default=32768, help="token budget of one context")
    parser.add_argument("--max-mem-mb", type=float, default=None, help="memory budget of one cell (MiB)")
    parser.add_argument("--answer-tokens", type=int, default=12, help="tokens generated per decision")
    parser.add_argument("--repeats", type=int, default=MIN_REPEATS,
                        help=f"runs per timed figure (the median is reported; at least {MIN_REPEATS})")
    parser.add_argument("--distinct-frames", type=int, default=4, help="real frames encoded per rate, then cycled")
    parser.add_argument("--seed", type=int, default=0, help="model weights and frames")
    parser.add_argument("--device", default="auto", help="cpu, cuda or auto")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default on CPU: 1, see run())")
    parser.add_argument("--quick", action="store_true", help=f"frames {QUICK_FRAMES} at rate 16 only")
    parser.add_argument("--json", action="store_true", help="one JSON line per cell, then a summary line")


# ----------------------------------------------------------------------------------- measuring
def _kv_mb(cache: Any) -> float:
    total = 0
    for layer in getattr(cache, "layers", []):
        if hasattr(layer, "nbytes"):
            total += layer.nbytes()
            continue
        for t in (getattr(layer, "keys", None), getattr(layer, "values", None)):
            if t is not None:
                total += t.numel() * t.element_size()
    return total / 2**20


def lm_shape(hidden: int, kv_heads: int | None = None) -> tuple[int, int, int]:
    """(heads, kv_heads, intermediate) of a small LM with Qwen2.5-VL-3B's proportions.

    3B has hidden 2048, 16 query heads of width 128 per 2 key/value heads (GQA 8:1) and an MLP
    5.375x wide, so its KV cache holds 2 x 256 numbers per token and layer: a quarter of the hidden
    width. The proportions matter here: a decision reads every weight once per token but also the
    whole KV cache, so a toy model with a relatively wider cache would overstate how decisions grow
    with memory. Heads are hidden/8 wide (at most 128), so there are at least 8 and GQA stays 8:1:
    hidden 256 gets 8 heads of 32 and one key/value head, the cache-to-width ratio of 3B.
    """
    head_dim = max(8, min(128, hidden // 8))
    heads = max(1, hidden // head_dim)
    kv = kv_heads if kv_heads is not None else max(1, heads // 8)
    if heads % kv:
        from navmem.errors import NavmemError

        raise NavmemError(f"--kv-heads {kv} must divide the {heads} attention heads of hidden size {hidden}")
    return heads, kv, int(round(hidden * 5.375 / 64)) * 64


class RateBench:
    """Everything one rate needs: its navigator, prompt pieces and a few embedded real frames."""

    def __init__(self, rate: int, args: argparse.Namespace, device: Any) -> None:
        """Build the navigator and embed `--distinct-frames` random frames once."""
        import torch

        from navmem.policies.astra.memory import StreamingMemory
        from navmem.policies.astra.prompt import frame_segment_ids, prompt_prefix_ids, query_suffix_ids
        from navmem.policies.astra.tiny import TinyShape, tiny_navigator, tiny_tokenizer

        self.rate, self.device, self.args = rate, device, args
        self.sync = synchronizer(device)
        heads, kv_heads, intermediate = lm_shape(args.hidden, args.kv_heads)
        shape = TinyShape(
            hidden_size=args.hidden, num_hidden_layers=args.layers, intermediate_size=intermediate,
            num_attention_heads=heads, num_key_value_heads=kv_heads, max_position_embeddings=131072,
        )  # fmt: skip
        self.nav = tiny_navigator(rate=rate, seed=args.seed, shape=shape).to(device).eval()
        tok = tiny_tokenizer()
        self.tpf = self.nav.tokens_per_frame(args.height, args.width)
        self.prefix_ids = torch.tensor([prompt_prefix_ids(tok, "Find the chair in the kitchen.")])
        self.query_ids = torch.tensor([query_suffix_ids(tok)])
        g = torch.Generator().manual_seed(args.seed)
        self.mem = StreamingMemory(self.nav, max_frames=None)
        self.prefix = self.mem.embed(self.prefix_ids)
        self.segments, self.segment_inputs, encode = [], [], []
        for i in range(max(1, args.distinct_frames) + 1):
            pose = ((0.25 * i, 0.0, -0.5 * i), 0.2618 * i)
            ids = torch.tensor([frame_segment_ids(tok, pose, self.tpf)])
            frame = torch.rand(1, 3, args.height, args.width, generator=g)
            seg_holder: list[Any] = []
            encode.append(time_once(lambda: seg_holder.append(self.mem.embed(ids, frame)), self.sync))
            if i < max(1, args.distinct_frames):
                self.segments.append(seg_holder[0])
            else:  # the spare frame is the one `append` adds
                self.segment_inputs = [ids, frame]
        self.encode = Timing.of(encode)
        self.segment_tokens = statistics.mean(s.length for s in self.segments)
        # warm-up: the first calls pay one-off allocations and kernel selection, not memory cost
        self.mem.load(self.prefix, self.segments)
        for _ in range(2):
            self.mem.decide(self.query_ids, max_new_tokens=args.answer_tokens)

    def context_tokens(self, frames: int) -> int:
        """Memory tokens for `frames` frames, as the cycled segments make it."""
        return self.prefix.length + sum(self.segments[i % len(self.segments)].length for i in range(frames))

    def measure(self, frames: int) -> Cell:
        """Measure one cell (or say why it does not fit)."""
        args, device = self.args, self.device
        cell = Cell(
            frames=frames, rate=self.rate, tokens_per_frame=self.tpf, context_tokens=self.context_tokens(frames),
            fits=True,
            visual_tokens=f"reused: {len(self.segments)} distinct real frames cycled to fill the memory",
        )  # fmt: skip
        needed = cell.context_tokens + self.query_ids.shape[1] + args.answer_tokens
        if needed > args.max_context_tokens:
            cell.fits = False
            cell.why = (
                f"context of {needed} tokens ({frames} frames x ~{self.segment_tokens:.0f} + prompt, question, "
                f"answer) exceeds the budget of {args.max_context_tokens} tokens"
            )
            return cell
        mem, sync, n = self.mem, self.sync, args.repeats
        segs = [self.segments[i % len(self.segments)] for i in range(frames)]
        cell.record("encode", self.encode)
        meter = PeakMemory(device)
        with meter:
            cell.record("prefill", repeat(lambda: mem.load(self.prefix, segs), n, sync))
            cell.kv_cache_mb = _kv_mb(mem.cache)
            cell.record("decision", repeat(lambda: mem.decide(self.query_ids, max_new_tokens=args.answer_tokens), n, sync))

            def recompute() -> None:
                mem.rebuild()
                mem.decide(self.query_ids, max_new_tokens=args.answer_tokens)

            cell.record("recompute", repeat(recompute, n, sync))
            # each append adds one frame: after the repeats the memory is n frames longer (dropped below)
            cell.record("append", repeat(lambda: mem.append(*self.segment_inputs), n, sync))
        cell.peak_mem_mb = meter.peak_mb()
        cell.extra["peak_mem_method"] = meter.method
        mem.load(self.prefix, [])  # release the big cache before the next cell
        if args.max_mem_mb is not None and cell.peak_mem_mb > args.max_mem_mb:
            cell.fits = False
            cell.why = f"peak memory {cell.peak_mem_mb:.0f} MiB exceeds the budget of {args.max_mem_mb:.0f} MiB"
        return cell


def paired_ratios(bench: RateBench, rounds: int) -> dict[str, Any]:
    """The acceptance ratios measured interleaved: 50 vs 500 frames, recompute vs decision at 200.

    The grid's cells run minutes apart, so on a shared machine their ratio also measures how the
    load changed. Here the four pieces of work alternate in every round in one process, each round
    gives one ratio, and the median over rounds is quoted, with the minimum and maximum beside it.
    """
    from navmem.policies.astra.memory import StreamingMemory

    args = bench.args
    mems = {}
    for n in (50, 200, 500):
        if bench.context_tokens(n) + bench.query_ids.shape[1] + args.answer_tokens > args.max_context_tokens:
            return {}
        mems[n] = StreamingMemory(bench.nav, max_frames=None)
        mems[n].load(bench.prefix, [bench.segments[i % len(bench.segments)] for i in range(n)])

    def decide(n: int) -> Any:
        return lambda: mems[n].decide(bench.query_ids, max_new_tokens=args.answer_tokens)

    def recompute() -> None:
        mems[200].rebuild()
        mems[200].decide(bench.query_ids, max_new_tokens=args.answer_tokens)

    work = {"decision_50": decide(50), "decision_500": decide(500), "decision_200": decide(200), "recompute_200": recompute}
    times = interleaved(work, rounds, bench.sync)
    out: dict[str, Any] = {"rounds": len(times["decision_50"])}
    for name, series in times.items():
        out |= Timing.of(series).fields(name)
    for name, (num, den) in {
        "decision_500_over_50": ("decision_500", "decision_50"),
        "recompute_over_decision_200": ("recompute_200", "decision_200"),
    }.items():
        ratio = paired_ratio(times[num], times[den])
        out[name] = round(ratio.median, 3)
        out[f"{name}_min"], out[f"{name}_max"] = round(ratio.min, 3), round(ratio.max, 3)
    return out


# ----------------------------------------------------------------------------------- reporting
def summarise(cells: list[Cell], paired: dict[str, Any] | None = None) -> dict[str, Any]:
    """The acceptance ratios (at the rate giving ~30 tokens per frame, 16x) and Tab. 3-style ratios.

    With `paired` (see `paired_ratios`) the two timing checks use the side-by-side figures; the
    ratios of the grid's own cells are printed beside them.
    """
    by = {(c.frames, c.rate): c for c in cells}
    out: dict[str, Any] = {"summary": True}
    c50, c200, c500 = by.get((50, 16)), by.get((200, 16)), by.get((500, 16))
    checks: dict[str, bool] = {}
    if c500 is not None:
        out["tokens_per_frame_16x"] = c500.tokens_per_frame
        checks["500_frames_x_30_tokens_runs"] = c500.fits and c500.decision_s is not None
    if c50 and c500 and c50.decision_s and c500.decision_s:
        out["cells_decision_500_over_50"] = c500.decision_s / c50.decision_s
    if c200 and c200.decision_s and c200.recompute_s:
        out["cells_recompute_over_decision_200"] = c200.recompute_s / c200.decision_s
    if paired:
        out["paired"] = paired
    d_ratio = (paired or {}).get("decision_500_over_50", out.get("cells_decision_500_over_50"))
    r_ratio = (paired or {}).get("recompute_over_decision_200", out.get("cells_recompute_over_decision_200"))
    if d_ratio is not None:
        out["decision_500_over_50"] = d_ratio
        checks["decision_500_at_most_3x_decision_50"] = d_ratio <= 3.0
    if r_ratio is not None:
        out["recompute_over_decision_200"] = r_ratio
        checks["recompute_200_at_least_10x_decision_200"] = r_ratio >= 10.0
    u50 = by.get((50, 1))
    if u50 and c50 and u50.fits and c50.fits:
        out["50_frames_1x_over_16x"] = {
            "context_tokens": u50.context_tokens / c50.context_tokens,
            "prefill_s": u50.prefill_s / c50.prefill_s,  # type: ignore[operator]
            "decision_s": u50.decision_s / c50.decision_s,  # type: ignore[operator]
            "kv_cache_mb": u50.kv_cache_mb / c50.kv_cache_mb,  # type: ignore[operator]
        }
    out["checks"] = checks
    out["pass"] = bool(checks) and all(checks.values())
    return out


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def print_table(cells: list[Cell], summary: dict[str, Any]) -> None:
    """A human-readable table; "-" where a cell does not fit, with the reasons below."""
    head = f"{'frames':>6} {'rate':>4} {'tok/fr':>6} {'context':>8} {'prefill_s':>9} {'decide_s':>9} "
    head += f"{'recomp_s':>9} {'append_s':>9} {'peak_MiB':>9} {'kv_MiB':>8}"
    print(head)
    for c in cells:
        print(
            f"{c.frames:>6} {c.rate:>3}x {c.tokens_per_frame:>6} {c.context_tokens:>8} {_fmt(c.prefill_s, '9.3f')} "
            f"{_fmt(c.decision_s, '9.4f')} {_fmt(c.recompute_s, '9.3f')} {_fmt(c.append_s, '9.4f')} "
            f"{_fmt(c.peak_mem_mb, '9.1f')} {_fmt(c.kv_cache_mb, '8.1f')}"
        )
    for c in cells:
        if not c.fits:
            print(f"- {c.frames} frames at {c.rate}x: {c.why}")
    if cells:
        print(f"note: visual tokens {cells[0].visual_tokens}; peak memory by {cells[0].extra.get('peak_mem_method', 'n/a')}")
    print("ratios:", json.dumps({k: v for k, v in summary.items() if k != "summary"}))


def run(args: argparse.Namespace) -> int:
    """Run the grid; returns 0 when the acceptance checks pass (or were not all in the grid), 1 otherwise."""
    import torch

    from navmem.errors import NavmemError

    frames = tuple(args.frames or (QUICK_FRAMES if args.quick else FRAMES))
    rates = tuple(args.rates or (QUICK_RATES if args.quick else RATES))
    if any(f < 1 for f in frames):
        raise NavmemError(f"--frames must be positive, got {list(frames)}")
    if args.device == "auto":
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise NavmemError("--device cuda asked for, but no CUDA device is available")
    # One intra-op thread on CPU unless asked: with torch's default of one thread per core, a core
    # busy with anything else leaves OpenMP's threads spinning at each barrier, and a 200-frame
    # decision took 0.77 s instead of 0.06 s on a 2-core machine with one core loaded.
    threads = args.threads if args.threads is not None else (1 if device.type == "cpu" else None)
    if threads is not None:
        torch.set_num_threads(max(1, threads))
    cells: list[Cell] = []
    paired: dict[str, Any] = {}
    for rate in rates:
        bench = RateBench(rate, args, device)
        if rate == 16 and {50, 200, 500} <= set(frames):
            paired = paired_ratios(bench, args.repeats)
        for n in sorted(frames):
            cell = bench.measure(n)
            cells.append(cell)
            if args.json:
                print(json.dumps(cell.json_line()), flush=True)
        del bench
    summary = summarise(cells, paired)
    summary["threads"] = torch.get_num_threads()
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        print_table(cells, summary)
    return 0 if summary["pass"] or not summary["checks"] else 1


if __name__ == "__main__":  # pragma: no cover - `navmem bench memory` is the entry point
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
