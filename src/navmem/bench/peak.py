"""Peak memory growth over a block of work, the figure every benchmark's `peak_mem_mb` reports.

On CPU it is the growth of the process's peak resident set: the kernel's high-water mark (`VmHWM`)
is reset through `/proc/self/clear_refs` and freed heap is returned with `malloc_trim` before the
block, so the figure is VmHWM after minus VmRSS before (`ru_maxrss` deltas only when /proc is
unavailable: then a block smaller than an earlier one reads 0). tracemalloc is not used: it only
sees Python's allocator, not torch's. On CUDA it is `torch.cuda.max_memory_allocated` after
`reset_peak_memory_stats`.
"""

from __future__ import annotations

import ctypes
import re
import resource
from typing import Any


class PeakMemory:
    """Peak memory growth over a block of work (see the module docstring for the method)."""

    def __init__(self, device: Any) -> None:
        """`device` is a torch.device; CUDA uses the allocator's own statistics."""
        self.device = device
        self.method = "cuda.max_memory_allocated" if device.type == "cuda" else self._cpu_method()
        self._start = 0.0

    @staticmethod
    def _cpu_method() -> str:
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            return "VmHWM-VmRSS (clear_refs)"
        except OSError:
            return "ru_maxrss delta"

    @staticmethod
    def _status_kb(key: str) -> float:
        with open("/proc/self/status") as f:
            match = re.search(rf"^{key}:\s+(\d+)", f.read(), re.M)
        return float(match.group(1)) if match else 0.0

    def __enter__(self) -> PeakMemory:
        import torch

        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self._start = torch.cuda.memory_allocated(self.device) / 2**20
            return self
        try:  # return freed heap to the OS so the baseline RSS is the live memory
            ctypes.CDLL("libc.so.6").malloc_trim(0)
        except (OSError, AttributeError):
            pass
        if self.method.startswith("VmHWM"):
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            self._start = self._status_kb("VmRSS") / 1024
        else:
            self._start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def peak_mb(self) -> float:
        """Peak growth in MiB since `__enter__`."""
        import torch

        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            return torch.cuda.max_memory_allocated(self.device) / 2**20 - self._start
        if self.method.startswith("VmHWM"):
            return max(0.0, self._status_kb("VmHWM") / 1024 - self._start)
        return max(0.0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - self._start)
