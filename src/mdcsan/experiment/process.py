"""Helpers for the training subprocesses that the runners start: the lock a configuration is
trained under, relaying a subprocess's output, and why a process failed."""

from __future__ import annotations

import codecs
import os
import re
import socket
import time
from pathlib import Path
from typing import IO

try:
    import fcntl
except ImportError:  # Windows: configurations are not locked against concurrent grids
    fcntl = None  # type: ignore[assignment]


def claim_lock(path: Path) -> int | None:
    """An open file descriptor holding an exclusive lock on ``path`` (-1 where locks are not
    available), or None when another process holds it. The lock is the kernel's (``flock``), taken
    atomically, and it ends with the last process holding the descriptor, however that process
    ends: a killed holder leaves no stale lock behind. Who holds it (:func:`lock_owner`) is written
    into the file."""
    if fcntl is None:
        return -1
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{socket.gethostname()} pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode(),
              0)
    return fd


def lock_owner(path: Path) -> str:
    """Who took the lock on ``path`` last (:func:`claim_lock`), e.g. ``node1 pid 4242 since
    2026-12-24 10:00:00``: the holder, when the lock is held; ``an unknown process`` where the
    file says nothing (a lock taken by another program)."""
    try:
        text = path.read_text().strip()
    except OSError:
        text = ""
    return text or "an unknown process"


def relay(source: IO[bytes], target: IO[str]) -> str:
    """Copy ``source`` to ``target`` as it comes (progress bars included); the last 4000 characters."""
    decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
    tail = ""
    while chunk := source.read1(4096):  # type: ignore[attr-defined]
        text = decoder.decode(chunk)
        target.write(text)
        target.flush()
        tail = (tail + text)[-4000:]
    return tail


def last_line(text: str) -> str:
    """The last non-blank line of ``text`` (lines end at a newline or a carriage return), stripped;
    ``""`` when there is none."""
    lines = [line.strip() for line in re.split(r"[\r\n]+", text) if line.strip()]
    return lines[-1] if lines else ""


def exit_reason(code: int, stderr_tail: str) -> str:
    """Why a training process failed: its exit status and the last line it wrote to stderr."""
    last = last_line(stderr_tail)
    return f"exit status {code}" + (f": {last}" if last else "")
