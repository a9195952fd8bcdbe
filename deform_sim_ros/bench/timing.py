"""Timing helpers: CPU time (this process), medians over repeats.

The machine is shared: CPU time (``time.process_time_ns``) is less disturbed by other processes
than wall time, and every comparison is made between quantities measured in the same run.
"""
from __future__ import annotations

import statistics
import time


def cpu_ns() -> int:
    return time.process_time_ns()


def median_cpu_us(fn, repeats: int = 5, inner: int = 1, warmup: int = 1) -> float:
    """Median over ``repeats`` of the CPU time of ``inner`` calls of ``fn()``, per call, in µs."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.process_time_ns()
        for _ in range(inner):
            fn()
        samples.append((time.process_time_ns() - t0) / 1e3 / inner)
    return float(statistics.median(samples))


def median_wall_us(fn, repeats: int = 5, inner: int = 1, warmup: int = 1) -> float:
    """As :func:`median_cpu_us` with ``time.perf_counter_ns`` (wall clock)."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter_ns() - t0) / 1e3 / inner)
    return float(statistics.median(samples))
