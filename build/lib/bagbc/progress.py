"""Progress for long work: rich bars on a terminal, plain lines in a log file.

When stderr is not a terminal (CI, ``nohup``, a cluster job's log), rich's live bars collapse to
one truncated final line (``train single ━━━ 20… 0:… eta 0…``); there each task prints a plain,
unwrapped line every ~10% instead (and at its end), as tqdm does in a file::

    train pick5: 300/3000 (10%) 0:00:41 eta 0:06:09 loss 0.0412 lr 1.2e-03 1874 samples/s

``BAGBC_PROGRESS=0`` silences both; ``BAGBC_PROGRESS=plain`` prints lines on a terminal too.
"""

from __future__ import annotations

import os
import sys
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

console = Console(stderr=True)

#: A plain line every this fraction of a task.
LINE_EVERY = 0.1


def _hms(seconds: float) -> str:
    s = int(max(0, seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class LineProgress:
    """rich.progress.Progress's calls that bagbc makes (add_task, update, advance), as plain lines."""

    def __init__(self, stream=None):
        self.stream = stream
        self.tasks: dict[int, dict] = {}

    def __enter__(self) -> "LineProgress":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def add_task(self, description: str, total: float | None = None, completed: float = 0, **fields) -> int:
        tid = len(self.tasks)
        self.tasks[tid] = {"description": description, "total": total, "completed": completed,
                           "start": completed, "t0": time.monotonic(), "fields": dict(fields),
                           "shown": self._tenth(total, completed)}
        return tid

    def advance(self, task_id: int, advance: float = 1) -> None:
        self.update(task_id, advance=advance)

    def update(self, task_id: int, *, advance: float | None = None, completed: float | None = None,
               total: float | None = None, **fields) -> None:
        t = self.tasks[task_id]
        if total is not None:
            t["total"] = total
        if completed is not None:
            t["completed"] = completed
        if advance is not None:
            t["completed"] += advance
        t["fields"].update(fields)
        tenth = self._tenth(t["total"], t["completed"])
        if tenth > t["shown"]:
            t["shown"] = tenth
            self._line(t)

    @staticmethod
    def _tenth(total, completed) -> int:
        if not total:
            return 0
        return int(min(completed, total) / total / LINE_EVERY + 1e-9)

    def _line(self, t: dict) -> None:
        done, total = t["completed"], t["total"]
        elapsed = time.monotonic() - t["t0"]
        rate = (done - t["start"]) / elapsed if elapsed > 0 else 0.0
        eta = _hms((total - done) / rate) if rate > 0 else "?"
        info = t["fields"].get("info", "")
        line = (f"{t['description']}: {done:g}/{total:g} ({done / total:.0%}) {_hms(elapsed)} eta {eta}"
                + (f" {info}" if info else ""))
        stream = self.stream or sys.stderr
        print(line, file=stream, flush=True)


def plain_lines() -> bool:
    """Plain lines rather than live bars: stderr is not a terminal (nor a notebook), or asked for."""
    mode = os.environ.get("BAGBC_PROGRESS", "1")
    return mode == "plain" or not (console.is_terminal or console.is_jupyter)


def progress(**kwargs) -> Progress | LineProgress:
    if os.environ.get("BAGBC_PROGRESS", "1") != "0" and plain_lines():
        return LineProgress()
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
        console=console,
        disable=os.environ.get("BAGBC_PROGRESS", "1") == "0",
        transient=False,
        **kwargs,
    )
