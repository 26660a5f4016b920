"""Repeated and interleaved timing, checked with a scripted clock instead of real time."""

from __future__ import annotations

import pytest

from navmem.bench import timing


class ScriptedClock:
    """perf_counter stand-in: each piece of work advances it by the next scripted duration."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def work(self, durations: list[float], log: list[str], name: str):
        def run() -> None:
            log.append(name)
            self.now += durations.pop(0)

        return run


@pytest.fixture()
def clock(monkeypatch):
    c = ScriptedClock()
    monkeypatch.setattr(timing.time, "perf_counter", c)
    return c


def test_repeat_takes_at_least_five_runs_and_reports_the_median(clock):
    log: list[str] = []
    t = timing.repeat(clock.work([3.0, 1.0, 2.0, 9.0, 4.0, 5.0], log, "a"), repeats=2)
    assert len(log) == 5 and t.n == 5
    assert (t.median, t.min, t.max) == (3.0, 1.0, 9.0)
    assert timing.repeat(clock.work([1.0] * 7, log, "b"), repeats=7).n == 7
    assert t.fields("x") == {"x_s": 3.0, "x_min_s": 1.0, "x_max_s": 9.0}


def test_interleaved_alternates_and_ratios_are_per_round(clock):
    log: list[str] = []
    a = clock.work([1.0, 1.0, 4.0, 1.0, 1.0], log, "a")
    b = clock.work([2.0, 2.0, 2.0, 2.0, 8.0], log, "b")
    times = timing.interleaved({"a": a, "b": b}, rounds=1)
    assert log == ["a", "b"] * 5
    ratio = timing.paired_ratio(times["b"], times["a"])
    # rounds: 2, 2, 0.5, 2, 8 -> the median 2 ignores the two disturbed rounds
    assert (ratio.median, ratio.min, ratio.max) == (2.0, 0.5, 8.0)
    with pytest.raises(ValueError):
        timing.paired_ratio([1.0], [])
