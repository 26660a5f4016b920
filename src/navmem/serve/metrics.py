"""What `GET /metrics` reports, in Prometheus' text format (version 0.0.4), with no client library.

Counters of steps, episodes and refusals by status, the gauge of open episodes, and a histogram
of step latency (from the request's arrival to its reply, the model's wait included) and of
batch sizes. Updated from the event loop only, so no lock is needed.
"""

from __future__ import annotations

from collections import Counter

LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


class Histogram:
    """Cumulative buckets, a sum and a count, as Prometheus expects."""

    def __init__(self, buckets: tuple[float, ...]) -> None:
        """`buckets`: the upper bounds, ascending (+Inf is added)."""
        self.buckets = buckets
        self.counts = [0] * len(buckets)
        self.total = 0.0
        self.count = 0

    def observe(self, value: float) -> None:
        """Count one observation."""
        self.total += value
        self.count += 1
        for i, bound in enumerate(self.buckets):
            if value <= bound:
                self.counts[i] += 1

    def lines(self, name: str) -> list[str]:
        """The histogram's sample lines."""
        out = [f'{name}_bucket{{le="{bound:g}"}} {count}' for bound, count in zip(self.buckets, self.counts)]
        out.append(f'{name}_bucket{{le="+Inf"}} {self.count}')
        out += [f"{name}_sum {self.total:.6f}", f"{name}_count {self.count}"]
        return out


class ServeMetrics:
    """The server's counters (module doc)."""

    def __init__(self) -> None:
        """All zero."""
        self.steps = 0
        self.episodes_opened = 0
        self.errors: Counter[int] = Counter()
        self.latency = Histogram(LATENCY_BUCKETS)

    def render(self, open_episodes: int, expired: int, batches: int, batched_steps: int, model_seconds: float) -> str:
        """The exposition text."""
        lines = [
            "# HELP navmem_episodes Open episodes.", "# TYPE navmem_episodes gauge", f"navmem_episodes {open_episodes}",
            "# HELP navmem_episodes_opened_total Episodes opened or reset.",
            "# TYPE navmem_episodes_opened_total counter", f"navmem_episodes_opened_total {self.episodes_opened}",
            "# HELP navmem_episodes_expired_total Episodes ended by the idle timeout.",
            "# TYPE navmem_episodes_expired_total counter", f"navmem_episodes_expired_total {expired}",
            "# HELP navmem_steps_total Steps answered.", "# TYPE navmem_steps_total counter",
            f"navmem_steps_total {self.steps}",
            "# HELP navmem_batches_total Model calls that ran steps (one per batch).",
            "# TYPE navmem_batches_total counter", f"navmem_batches_total {batches}",
            "# HELP navmem_batched_steps_total Steps run in those calls.",
            "# TYPE navmem_batched_steps_total counter", f"navmem_batched_steps_total {batched_steps}",
            "# HELP navmem_model_seconds_total Seconds the model thread spent stepping agents.",
            "# TYPE navmem_model_seconds_total counter", f"navmem_model_seconds_total {model_seconds:.6f}",
            "# HELP navmem_errors_total Requests refused, by HTTP status.", "# TYPE navmem_errors_total counter",
        ]  # fmt: skip
        lines += [f'navmem_errors_total{{status="{code}"}} {n}' for code, n in sorted(self.errors.items())]
        lines += ["# HELP navmem_step_seconds Step latency, arrival to reply.", "# TYPE navmem_step_seconds histogram"]
        lines += self.latency.lines("navmem_step_seconds")
        return "\n".join(lines) + "\n"
