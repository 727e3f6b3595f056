"""One writer per run folder: an exclusive ``flock`` on ``RUN/.lock`` while a trainer works in it.

The kernel drops an ``flock`` when its process ends, however it ends (``kill -9`` included), so a lock
file left behind never blocks a later run. The file holds the holder's PID, which a refused second
process names. Within one process the lock is taken once per folder (a second trainer call in the same
process, e.g. after an earlier one raised, reuses it); :func:`release_run_lock` gives it back.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["LOCK_NAME", "RunFolderBusy", "acquire_run_lock", "release_run_lock"]

#: the lock file inside the run folder (a folder holding only it counts as empty)
LOCK_NAME = ".lock"

_held: dict[str, int] = {}  # real path of a run folder -> the open descriptor holding its lock


class RunFolderBusy(ValueError):
    """Another process holds the run folder's lock (it is training into the same ``--out``)."""


def _holder(path: Path) -> str:
    """The PID in the lock file and, where ``/proc`` shows it, that process' command line."""
    try:
        pid = path.read_text().strip()
    except OSError:
        pid = ""
    if not pid.isdigit():
        return "PID unknown"
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        cmd = ""
    return f"PID {pid}" + (f": {cmd[:200]}" if cmd else "")


def acquire_run_lock(folder: str | os.PathLike[str]) -> None:
    """Take the lock of ``folder`` (created if missing) without waiting.

    Raises:
        RunFolderBusy: another process holds it; the message names the folder and that process' PID.
    """
    try:
        import fcntl
    except ImportError:  # no flock on this platform: no lock
        return
    folder = Path(folder)
    key = os.path.realpath(folder)
    if key in _held:
        return
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise RunFolderBusy(f"{folder} is in use by another run ({_holder(path)}); wait for it to finish or stop "
                            "it, or use another --out") from None
    except BaseException:
        os.close(fd)
        raise
    mine = f"{os.getpid()}\n".encode()
    if os.pread(fd, 64, 0) != mine:
        os.ftruncate(fd, 0)
        os.pwrite(fd, mine, 0)
    _held[key] = fd


def release_run_lock(folder: str | os.PathLike[str]) -> None:
    """Give the lock of ``folder`` back (nothing when this process does not hold it)."""
    fd = _held.pop(os.path.realpath(folder), None)
    if fd is not None:
        os.close(fd)  # closing the last descriptor drops the flock
