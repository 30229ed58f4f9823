"""Tiny timing helper shared by the benchmarks: median of repeated batches, in microseconds."""

from __future__ import annotations

import time
from collections.abc import Callable


def median_us(fn: Callable[[], object], repeat: int = 31, number: int = 200) -> float:
    """Median over ``repeat`` batches of the mean time of ``number`` calls, in microseconds."""
    fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number * 1e6)
    samples.sort()
    return samples[len(samples) // 2]
