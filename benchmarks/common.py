"""Helpers for the benchmarks: timing, a work folder, printing figures in one format, and keeping
them in a record (``--record``) that the speed page is generated from (``speed_page.py``)."""

from __future__ import annotations

import os
import resource
import sys
import time
from contextlib import contextmanager
from pathlib import Path

OUT = Path(os.environ.get("BAGBC_BENCH_OUT", Path(__file__).resolve().parent.parent / "bench-out"))

#: The code as the speed issue found it (lit cameras, no one-frame choice, no collection freeze, the
#: training loop before any speed work): the "before" of the benchmarks that compare old and new.
BEFORE_SPEED = "063afa5^"

#: The record every report() also lands in (``--record``), or None; ``BENCH``: the benchmark running.
RECORD: Path | None = None
BENCH = Path(sys.argv[0]).stem


def report(name: str, **figures) -> None:
    """One line per measurement: `name key=value ...` (machine-readable); kept in RECORD if set."""
    parts = []
    for k, v in figures.items():
        parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    print(f"{name} " + " ".join(parts), flush=True)
    if RECORD is not None:
        keep(RECORD, BENCH, name, figures)


def bench_command(argv: list[str]) -> str:
    """The command as a user types it from the repository's root, less ``--record`` (where the
    figures were kept is not how they were made)."""
    args, skip = [], False
    for a in argv[1:]:
        if skip:
            skip = False
        elif a == "--record":
            skip = True
        elif not a.startswith("--record="):
            args.append(a)
    return " ".join(["python", f"benchmarks/{Path(argv[0]).name}", *args])


def keep(record: Path, bench: str, name: str, figures: dict) -> None:
    """Put one measurement into ``record`` (JSON: the newest figures per measurement name), with
    the command, commit, machine and date that made it."""
    import json

    from bagbc.experiments.runner import provenance
    from bagbc.files import write_json_atomic

    try:
        kept = json.loads(record.read_text()) if record.exists() else {"measurements": {}}
    except (OSError, ValueError) as e:  # never start afresh over a record that holds figures
        sys.exit(f"error: cannot read the benchmark record {record}: {e}; move it aside to start a new one")
    command = bench_command(sys.argv)
    figures = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in figures.items()}
    kept["measurements"][name] = {"bench": bench, "figures": figures, **provenance(command)}
    record.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(record, kept)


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


#: This checkout's own ``src``: the "after" of the benchmarks that compare old and new code.
SRC = Path(__file__).resolve().parent.parent / "src"


def source_at(commit: str, part: str) -> Path | None:
    """This repository's ``src`` at ``commit`` (``git archive``) in a fresh temporary folder, for
    benchmarks that run old and new code side by side; None, saying that ``part`` is skipped, when
    the commit is not in this checkout's history (a shallow clone)."""
    import subprocess
    import tarfile
    import tempfile

    root = Path(__file__).resolve().parent.parent
    try:
        tar = subprocess.run(["git", "-C", str(root), "archive", commit, "src"], capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        print(f"{part}: skipped ({commit} is not in this checkout's history)", flush=True)
        return None
    old = Path(tempfile.mkdtemp(prefix="bagbc-at-"))
    (old / "src.tar").write_bytes(tar.stdout)
    with tarfile.open(old / "src.tar") as t:
        t.extractall(old, filter="data")
    return old / "src"


def bagbc_at(src: Path, *argv: str) -> None:
    """Run ``bagbc ARGV`` with the package from ``src`` (quiet: no progress, no output)."""
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(src), "BAGBC_PROGRESS": "0"}
    subprocess.run([sys.executable, "-m", "bagbc.cli", *argv], env=env, check=True, stdout=subprocess.DEVNULL)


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
    record_arg(ap)
    args = ap.parse_args()
    use_record(args)
    return args


def record_arg(ap) -> None:
    ap.add_argument("--record", type=Path, metavar="JSON",
                    help="also keep every figure in this record (e.g. results/speed/speed.json), newest per name, "
                         "for the speed page: python benchmarks/speed_page.py RECORD --page docs/results/speed.md")


def use_record(args) -> None:
    global RECORD
    RECORD = args.record
