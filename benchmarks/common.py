"""Helpers for the benchmarks: timing, a work folder, printing figures in one format."""

from __future__ import annotations

import os
import resource
import time
from contextlib import contextmanager
from pathlib import Path

OUT = Path(os.environ.get("BAGBC_BENCH_OUT", Path(__file__).resolve().parent.parent / "bench-out"))


def report(name: str, **figures) -> None:
    """One line per measurement: `name key=value ...` (machine-readable)."""
    parts = []
    for k, v in figures.items():
        parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    print(f"{name} " + " ".join(parts), flush=True)


@contextmanager
def timer():
    t = {"s": 0.0}
    t0 = time.perf_counter()
    yield t
    t["s"] = time.perf_counter() - t0


def best_mean_seconds(f, repeats: int = 30, rounds: int = 3) -> float:
    """The best of ``rounds`` mean times of ``repeats`` calls of ``f`` (after 3 warm-up calls), CUDA
    synchronised when present: noise from other work only ever adds time, so the best is the cost."""
    import torch

    sync = torch.cuda.synchronize if torch.cuda.is_available() else (lambda: None)
    for _ in range(3):
        f()
    best = float("inf")
    for _ in range(rounds):
        sync()
        t0 = time.perf_counter()
        for _ in range(repeats):
            f()
        sync()
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bench_args(doc: str, parts: list[str] | None = None):
    """A benchmark's command line: ``--help`` prints its docstring (what it measures, how to read
    it) instead of running it; ``parts``: the names of the pieces it can run alone (positional,
    optional). Returns the parsed arguments (``.part``: the piece asked for, or None: all)."""
    import argparse

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    if parts:
        ap.add_argument("part", nargs="?", choices=parts, help="run only this piece (default: the whole benchmark)")
    return ap.parse_args()
