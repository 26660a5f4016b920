"""load on loopback: concurrent clients against `navmem serve`, batched against unbatched, and its memory over a soak.

A `navmem serve --agent hiermem` process (the tiny random checkpoint unless `--checkpoint`) is
started twice per round, once with batching (`--max-batch` = the clients) and once without
(`--max-batch 1`), in alternating order (A B, B A, ...), so each round's ratio sees one state of a
shared machine. In each run `--clients` threads each open an episode and take `--steps` steps
over HTTP (random frames, raw, `--size` px): figures are errors (must be 0), p50 / p99 step
latency seen by the client, throughput (steps / wall second), and from the server's /metrics the
model thread's milliseconds per step and the mean batch (what batching saves the model, apart
from what HTTP and the clients cost the machine). A soak then runs against one
batched server: waves of `--clients` episodes of about 1,000 / clients steps each, closed as they
end, until `--soak-steps` steps; the server's resident memory (VmRSS) is read after 1,000 steps and at the
end. Prints one JSON line per run and a summary line: medians, the median of the per-round
throughput ratios, and the RSS growth. Usage: ``navmem bench serve [--clients 16] [--steps 200]``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

RSS_CHECKPOINT = 1000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of the benchmark."""
    parser.add_argument("--checkpoint", default=None, help="hiermem checkpoint (default: the tiny random one)")
    parser.add_argument("--clients", type=int, default=16, help="concurrent clients (default 16)")
    parser.add_argument("--steps", type=int, default=200, help="steps per client and run (default 200)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating batched/unbatched rounds (default 5)")
    parser.add_argument("--soak-steps", type=int, default=10_000, help="steps of the memory soak (default 10000)")
    parser.add_argument("--size", type=int, default=32, help="frame side in pixels (default 32)")


def _start(checkpoint: str, max_batch: int, clients: int) -> tuple[subprocess.Popen, str]:
    argv = [sys.executable, "-c", "import sys; from navmem.cli.main import main; sys.exit(main())", "serve",
            "--agent", "hiermem", "--checkpoint", checkpoint, "--port", "0", "--max-batch", str(max_batch),
            "--max-episodes", str(max(64, 2 * clients))]  # fmt: skip
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    assert proc.stderr is not None
    for line in proc.stderr:
        match = re.search(r"serving on (http://\S+) ", line)
        if match:
            threading.Thread(target=proc.stderr.read, daemon=True).start()  # drain the rest
            return proc, match.group(1)
    raise RuntimeError(f"navmem serve did not start (exit {proc.wait()})")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS")


def _client_run(url: str, index: int, steps: int, size: int, latencies: list[float], errors: list[str]) -> None:
    from navmem.client import Client

    client = Client(url)
    rng = np.random.default_rng(index)
    frames = [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(8)]
    try:
        eid = client.open_episode(episode_id=f"load-{index}", goals=[{"instruction": "go to the sofa"}],
                                  start_position=(0.0, 0.0, 0.0), camera={"width": size, "height": size}, seed=index)
        for t in range(steps):
            start = time.perf_counter()
            client.step(eid, frames[t % len(frames)])
            latencies.append(time.perf_counter() - start)
        client.close_episode(eid)
    except Exception as exc:  # counted, not raised: the figure is the error count
        errors.append(f"{type(exc).__name__}: {exc}")
    finally:
        client.disconnect()


def _load(url: str, clients: int, steps: int, size: int, offset: int = 0) -> dict[str, Any]:
    latencies: list[float] = []
    errors: list[str] = []
    threads = [threading.Thread(target=_client_run, args=(url, offset + i, steps, size, latencies, errors))
               for i in range(clients)]  # fmt: skip
    start = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    wall = time.perf_counter() - start
    ordered = sorted(latencies)
    return {
        "steps": len(latencies), "errors": len(errors), "first_error": errors[0] if errors else None,
        "p50_ms": round(1000 * ordered[len(ordered) // 2], 3) if ordered else None,
        "p99_ms": round(1000 * ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))], 3) if ordered else None,
        "steps_per_s": round(len(latencies) / wall, 2),
    }  # fmt: skip


def _server_counters(url: str) -> dict[str, float]:
    """The server's Prometheus counters (`GET /metrics`), name -> value."""
    import urllib.request

    with urllib.request.urlopen(f"{url}/metrics", timeout=30) as response:
        text = response.read().decode()
    return {line.split()[0]: float(line.split()[1]) for line in text.splitlines() if line and not line.startswith("#")}


def _one_run(checkpoint: str, batched: bool, args: argparse.Namespace) -> dict[str, Any]:
    proc, url = _start(checkpoint, args.clients if batched else 1, args.clients)
    try:
        result = _load(url, args.clients, args.steps, args.size)
        counters = _server_counters(url)
        steps = max(1.0, counters["navmem_steps_total"])
        return {"mode": "batched" if batched else "unbatched", **result,
                "model_ms_per_step": round(1000 * counters["navmem_model_seconds_total"] / steps, 3),
                "mean_batch": round(counters["navmem_batched_steps_total"] / max(1.0, counters["navmem_batches_total"]),
                                    2)}  # fmt: skip
    finally:
        proc.terminate()
        proc.wait()


def _soak(checkpoint: str, args: argparse.Namespace) -> dict[str, Any]:
    proc, url = _start(checkpoint, args.clients, args.clients)
    try:
        done, rss, errors, wave = 0, {}, 0, 0
        per_client = -(-RSS_CHECKPOINT // args.clients)  # waves of about 1,000 steps: RSS read after the first
        while done < args.soak_steps:
            steps = min(per_client, max(1, -(-(args.soak_steps - done) // args.clients)))
            result = _load(url, args.clients, steps, args.size, offset=1000 * wave)
            done += result["steps"]
            errors += result["errors"]
            wave += 1
            if RSS_CHECKPOINT not in rss and done >= RSS_CHECKPOINT:
                rss[RSS_CHECKPOINT] = (done, _rss_mb(proc.pid))
        first_steps, first = rss[RSS_CHECKPOINT]
        last = _rss_mb(proc.pid)
        return {"soak_steps": done, "soak_errors": errors, "rss_mb_at": first_steps, "rss_mb_first": round(first, 1),
                "rss_mb_last": round(last, 1), "rss_growth": round(last / first - 1.0, 4)}  # fmt: skip
    finally:
        proc.terminate()
        proc.wait()


def run(args: argparse.Namespace) -> int:
    """The rounds, then the soak; JSON lines on stdout."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = args.checkpoint
        if checkpoint is None:
            from navmem.agents.hiermem import build_hiermem_agent
            from navmem.policies.hiermem.checkpoint import save_checkpoint

            checkpoint = str(Path(tmp) / "tiny-hiermem")
            save_checkpoint(build_hiermem_agent(None, 3, None, {}).policy, checkpoint)
        runs: dict[str, list[dict[str, Any]]] = {"batched": [], "unbatched": []}
        ratios = []
        for r in range(args.rounds):
            order = (True, False) if r % 2 == 0 else (False, True)
            pair = {}
            for batched in order:
                result = _one_run(checkpoint, batched, args)
                print(json.dumps({"round": r, **result}), flush=True)
                pair[result["mode"]] = result
                runs[result["mode"]].append(result)
            ratios.append(pair["batched"]["steps_per_s"] / pair["unbatched"]["steps_per_s"])
        soak = _soak(checkpoint, args)
    summary: dict[str, Any] = {"clients": args.clients, "steps": args.steps, "rounds": args.rounds}
    for mode, results in runs.items():
        for key in ("p50_ms", "p99_ms", "steps_per_s", "model_ms_per_step", "mean_batch"):
            summary[f"{mode}_{key}"] = round(statistics.median(r[key] for r in results), 3)
        summary[f"{mode}_errors"] = sum(r["errors"] for r in results)
    summary["throughput_ratio_median"] = round(statistics.median(ratios), 3)
    summary["throughput_ratios"] = [round(x, 3) for x in ratios]
    print(json.dumps({**summary, **soak}), flush=True)
    return 0
