"""Benchmark and demo records (SPEC 8): one JSON object per line."""
from __future__ import annotations

import json
import os
import statistics
import time


def emit(record: dict, path: str | None = None) -> str:
    line = json.dumps(record, sort_keys=False)
    print(line, flush=True)
    if path:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, "a") as f:
            f.write(line + "\n")
    return line


def median_seconds(fn, repeats: int = 3) -> tuple[float, object]:
    """Median wall time of fn() over repeats, and the last result."""
    times, result = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), result
