"""Single-instance locks: an ``flock``-ed PID file in the data directory.

One server per data directory (``server.lock``) and one robot process per data directory
(``robot.lock``): on a real CAN adapter two hosts would drive one bus. The kernel releases an
``flock`` when its holder dies, however it dies, so a file left behind by a killed process never
blocks the next start; the PID written into the file only names the holder in the refusal.
The file is never deleted (deleting a lock file races with the next process taking it).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from pathlib import Path

SERVER_LOCK = "server.lock"
ROBOT_LOCK = "robot.lock"
ROBOT_LOCK_GRACE_S = 3.0  # how long a starting server waits for a dying robot process's lock


class LockHeld(ValueError):
    """Another live process holds the lock; ``pid`` is the one it wrote (None if unreadable).

    A ValueError: ``forklift serve`` reports it like any other refused start (exit code 2)."""

    def __init__(self, path: Path, pid: int | None, what: str) -> None:
        self.path, self.pid = path, pid
        holder = f"process {pid}" if pid else "another process"
        super().__init__(f"{what} already running: {holder} holds {path}")


def _holder(fd: int) -> int | None:
    with contextlib.suppress(OSError, ValueError):
        return int(os.pread(fd, 32, 0).decode().strip() or 0) or None
    return None


class PidLock:
    """``acquire`` takes the lock (non-blocking) or raises ``LockHeld``; ``release`` lets it go."""

    def __init__(self, path: str | Path, what: str = "a process") -> None:
        self.path = Path(path)
        self.what = what
        self._fd: int | None = None

    def acquire(self) -> PidLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = _holder(fd)
            os.close(fd)
            raise LockHeld(self.path, pid, self.what) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            os.close(fd)  # closing the only descriptor releases the flock

    def __del__(self) -> None:  # a holder dropped without release (e.g. a constructor that failed)
        self.release()

    @property
    def held(self) -> bool:
        return self._fd is not None


def check_free(path: str | Path, what: str, wait_s: float = 0.0) -> None:
    """Raise ``LockHeld`` if a live process holds ``path`` for longer than ``wait_s``; leaves the
    lock free either way. (The robot process of a server that was just killed needs a moment to
    die: a server restarted at once should not be refused for that.)"""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            PidLock(path, what).acquire().release()
            return
        except LockHeld:
            if time.monotonic() >= deadline:
                raise
        time.sleep(0.05)
