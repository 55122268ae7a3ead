"""Shared timing helpers for the benchmark scripts."""

from __future__ import annotations

import time
from collections.abc import Callable


def per_call(function: Callable[[], object], *, min_time: float = 0.3, repeats: int = 5) -> float:
    """Seconds per call: the best of ``repeats`` runs of at least ``min_time`` each."""
    function()
    calls = 1
    while True:
        start = time.perf_counter()
        for _ in range(calls):
            function()
        elapsed = time.perf_counter() - start
        if elapsed >= min_time / 4:
            break
        calls *= 4
    best = elapsed / calls
    for _ in range(repeats - 1):
        start = time.perf_counter()
        for _ in range(calls):
            function()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def interleaved(first, second, *, calls: int, rounds: int) -> tuple[float, float]:
    """Best seconds per call of each, over rounds of ``calls`` calls taken in turn."""
    best = [float("inf"), float("inf")]
    for _ in range(rounds):
        for index, function in enumerate((first, second)):
            start = time.perf_counter()
            for _ in range(calls):
                function()
            best[index] = min(best[index], (time.perf_counter() - start) / calls)
    return best[0], best[1]
