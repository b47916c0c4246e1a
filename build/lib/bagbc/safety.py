"""Guards that keep a command from destroying what it reads, and the cleaning of what killed runs
left behind.

``refuse_overlap``: an output (which ``--overwrite`` may delete) must not be, contain, or lie
inside any input of the same command. ``remove_stale``: temporary folders named with the pid of
the process that made them (``<name>-<pid>-...``) are removed once that process is gone.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from pathlib import Path

from bagbc.errors import UserError


def _inside(a: Path, b: Path) -> bool:
    """Whether ``a`` is ``b`` or lies inside it (both resolved)."""
    return a == b or b in a.parents


def refuse_overlap(out: Path, inputs: list[Path], out_flag: str = "--out") -> None:
    """A UserError when ``out`` is, contains, or lies inside one of ``inputs``."""
    o = Path(out).expanduser().resolve()
    for p in inputs:
        i = Path(p).expanduser().resolve()
        if _inside(o, i) or _inside(i, o):
            rel = "is" if o == i else ("lies inside" if _inside(o, i) else "contains")
            raise UserError(f"{out_flag} {out} {rel} the input {p}; choose an output apart from the inputs "
                            "(--overwrite never deletes an input)")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(folder: Path, prefix: str, max_age_without_pid: float = 3600.0) -> list[Path]:
    """Remove ``folder/prefix<pid>-*`` entries whose process no longer runs (entries whose name holds
    no pid: when older than ``max_age_without_pid`` seconds); returns what was removed."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    pat = re.compile(re.escape(prefix) + r"(\d+)-")
    for p in folder.iterdir():
        if not p.name.startswith(prefix):
            continue
        m = pat.match(p.name)
        try:
            stale = (not _alive(int(m.group(1)))) if m else time.time() - p.stat().st_mtime > max_age_without_pid
        except OSError:
            continue
        if stale and int(m.group(1) if m else -1) != os.getpid():
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def safe_component(name: str, what: str) -> str:
    """``name`` when it is usable as one path component (a folder named by a label); a UserError
    otherwise (empty, '.', '..', a separator, or a leading '-'), so that no label reaches outside
    the folder it names something in."""
    if (not isinstance(name, str) or not name or name in (".", "..") or "/" in name or "\\" in name
            or "\0" in name or name.startswith("-")):
        raise UserError(f"{what} {name!r} cannot name a folder: use letters, digits, '-', '_' or '.'")
    return name
