"""Writing a worker's output to its own log file (a Ray share, a sweep cell)."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path


@contextlib.contextmanager
def output_to_log(path: Path):
    """Send stdout and stderr to ``path`` (appended) and hide progress bars; restored on exit."""
    log = open(path, "a")
    old = sys.stdout, sys.stderr
    sys.stdout = sys.stderr = log
    os.environ["BAGBC_PROGRESS"] = "0"
    try:
        yield log
    finally:
        log.flush()
        sys.stdout, sys.stderr = old
        log.close()
