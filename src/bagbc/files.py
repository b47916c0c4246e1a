"""bagbc's small files, read and written in one place: a damaged file (missing, empty, truncated,
not JSON, of the wrong type) is one line naming it and what to do, a failed write (a full disk, a
read-only folder) is one line too, and every write is atomic (a temporary file beside the target,
then a rename), so a reader never sees half a file and a failed write leaves nothing behind.
``interrupts_held``: a write of several files that must not be cut short holds Ctrl-C and SIGTERM
until it ends."""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path

from bagbc.errors import UserError


def read_object(path: str | Path, fix: str) -> dict:
    """The JSON object in ``path``; anything else is a UserError naming the file and ``fix``
    (what the user can do, e.g. "the model folder is damaged: train it again")."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserError(f"{path} is missing; {fix}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path} is unreadable ({type(e).__name__}); {fix}") from None
    if not text.strip():
        raise UserError(f"{path} is empty; {fix}")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError:
        raise UserError(f"{path} is not valid JSON (truncated?); {fix}") from None
    if not isinstance(obj, dict):
        raise UserError(f"{path} holds a JSON {type(obj).__name__}, not an object; {fix}")
    return obj


def field(obj: dict, path: str | Path, key: str, kind: type | tuple[type, ...], fix: str):
    """``obj[key]``, which must be of ``kind``; otherwise a UserError naming the file and the key."""
    value = obj.get(key)
    if not isinstance(value, kind):
        got = "missing" if key not in obj else f"a {type(value).__name__}"
        raise UserError(f"{path}: '{key}' is {got}; {fix}")
    return value


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically; a failed write removes its temporary and is a UserError."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise UserError(f"cannot write {path}: {e.strerror or e}") from None


def write_json_atomic(path: str | Path, obj, compact: bool = False) -> None:
    """``obj`` as JSON (indented, or ``compact``: no spaces) written atomically to ``path``."""
    write_text_atomic(path, json.dumps(obj, separators=(",", ":")) if compact else json.dumps(obj, indent=1))


@contextmanager
def interrupts_held():
    """Ctrl-C and SIGTERM inside the block are held until it ends, then raised as KeyboardInterrupt,
    so that what it writes (e.g. a study's record after an evaluation) is written whole; a signal
    the process ignores stays ignored. Outside the main thread, a plain block."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s, h in old.items():
        if h is not signal.SIG_IGN:
            signal.signal(s, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if got:
        raise KeyboardInterrupt
