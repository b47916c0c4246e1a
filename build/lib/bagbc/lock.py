"""One writer per folder: an advisory lock held by the command that writes a folder.

The lock is a file beside the folder (``.NAME.lock`` in its parent), so that a command may delete
and recreate the folder itself while holding it. ``flock`` is released by the kernel when the
process ends, however it ends (kill -9 included), so a stale lock never blocks a retry.
"""

from __future__ import annotations

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path

from bagbc.errors import UserError


def lock_path(folder: Path) -> Path:
    folder = Path(folder).expanduser().absolute()
    return folder.parent / f".{folder.name}.lock"


def _holder(path: Path) -> str:
    try:
        text = path.read_text().strip()
    except OSError:
        return "another process"
    return f"pid {text}" if text else "another process"


@contextmanager
def folder_lock(folder: Path, command: str):
    """Hold the write lock of ``folder`` for the block; a second writer gets a UserError naming the
    first one's pid and command."""
    path = lock_path(folder)
    made = [p for p in [path.parent, *path.parent.parents] if not p.exists()]  # removed again if left empty
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot write to {folder}: {e.strerror} ({path.parent})") from None
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise UserError(f"cannot write to {folder}: {e.strerror} ({path})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise UserError(f"{folder} is being written by {_holder(path)}; wait for it to finish, "
                            "or choose another --out") from None
        try:  # the holder before us may have removed the file between our open and our lock
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()} ({command})\n".encode())
    try:
        yield
    finally:
        try:
            os.unlink(path)  # while still held: a waiter that opened it retries on the new file
        except OSError:
            pass
        os.close(fd)
        for p in made:
            try:
                p.rmdir()
            except OSError:
                break
