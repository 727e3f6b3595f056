"""Atomic file writes: a file either holds its complete content or does not exist.

Every writer goes through a temporary file in the same folder and ``os.replace``, so a job
killed mid-write never leaves a half-written file behind (resumable dataset preparation,
checkpoints). The files get the mode an ordinary ``open(path, "w")`` would give (``0o666`` less
the umask), not the temporary file's private ``0o600``. A job killed mid-write can leave its
temporary file (``.NAME.XXXX.tmp``); :func:`remove_stale_temporaries` clears them on resume.

Also here: the checks of an output path before work starts (:func:`check_writable_folder`,
:func:`check_writable_file`), reading ``.npy`` arrays with errors that name the file
(:func:`read_npy`), and strict JSON for printing (:func:`json_safe`).
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["atomic_write_bytes", "atomic_write_json", "atomic_save_npy", "atomic_save_image", "file_mode",
           "remove_stale_temporaries", "temporary_target", "UnwritableOutput", "check_writable_folder", "check_writable_file",
           "UnreadableArray", "read_npy", "json_safe", "dumps_strict"]

#: name pattern of the temporary files of the atomic writers: ``.NAME.XXXXXXXX.tmp``
TEMPORARY_GLOB = ".*.tmp"


def _umask() -> int:
    """The process umask, read without changing it where Linux shows it (``/proc/self/status``)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)  # elsewhere: set and restore (not thread-safe, but brief)
    os.umask(old)
    return old


def file_mode() -> int:
    """The mode a new file gets from ``open(path, "w")``: ``0o666`` less the umask."""
    return 0o666 & ~_umask()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parent folders are created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fchmod(f.fileno(), file_mode())  # mkstemp's 0o600 would survive the rename
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 2) -> Path:
    """JSON-encode ``obj`` (strict JSON: non-finite floats become ``null``) and write it atomically."""
    return atomic_write_bytes(path, (dumps_strict(obj, indent=indent) + "\n").encode())


def atomic_save_npy(path: str | os.PathLike[str], array: np.ndarray) -> Path:
    """``np.save`` to ``path`` atomically."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_save_image(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Encode ``image`` (uint8 or uint16, ``(H, W)`` or ``(H, W, C)``) by the file extension and write it."""
    import imageio.v3 as iio

    path = Path(path)
    data = iio.imwrite("<bytes>", image, extension=path.suffix)
    return atomic_write_bytes(path, data)


#: the name of a temporary file of :func:`atomic_write_bytes`: ``.`` target ``.`` mkstemp's 8 characters ``.tmp``
_TEMPORARY_NAME = re.compile(r"\.(?P<target>.+)\.[a-z0-9_]{8}\.tmp")


def temporary_target(path: str | os.PathLike[str]) -> Path | None:
    """The file a temporary of :func:`atomic_write_bytes` was to become (``None``: not such a temporary)."""
    path = Path(path)
    match = _TEMPORARY_NAME.fullmatch(path.name)
    return None if match is None else path.parent / match["target"]


def remove_stale_temporaries(folder: str | os.PathLike[str], recursive: bool = True,
                             targets: Callable[[Path], bool] | None = None) -> list[Path]:
    """Delete the temporary files (``.NAME.XXXXXXXX.tmp``) that killed atomic writes left in ``folder``.

    ``targets``: only those whose target file (:func:`temporary_target`) it accepts -- the files the
    caller writes, so a folder shared with other files keeps theirs. Call it only where no other process
    is writing into ``folder`` (a run or dataset being resumed). Returns the files removed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for p in (folder.rglob(TEMPORARY_GLOB) if recursive else folder.glob(TEMPORARY_GLOB)):
        target = temporary_target(p)
        if target is None or (targets is not None and not targets(target)):
            continue
        if p.is_file() and not p.is_symlink():
            try:
                p.unlink()
                removed.append(p)
            except FileNotFoundError:
                pass
    return removed


class UnwritableOutput(ValueError):
    """An output path that cannot be written (a file where a folder should be, no permission,
    a read-only file system); raised before any work starts."""


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _dangling_link(path: Path) -> Path | None:
    """``path`` or the first of its parents that is a symbolic link to nothing (``mkdir`` would fail on it)."""
    p = path.absolute()
    while p != p.parent:
        if p.is_symlink() and not p.exists():
            return p
        if p.exists():
            return None
        p = p.parent
    return None


def check_writable_folder(path: str | os.PathLike[str], what: str = "--out") -> Path:
    """Check that ``path`` is a folder this process can write into, or can be created; nothing is created.

    Raises:
        UnwritableOutput: naming ``what`` (the flag) and the reason.
    """
    path = Path(path)
    link = _dangling_link(path)
    if link is not None:
        raise UnwritableOutput(f"{what} {path}: {link} is a symbolic link to {os.readlink(link)}, which does not "
                               "exist (create its target, or use another path)")
    if path.exists():
        if not path.is_dir():
            raise UnwritableOutput(f"{what} {path}: is a file, not a folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise UnwritableOutput(f"{what} {path}: the folder is not writable ({_why(path)})")
        return path
    base = _nearest_existing(path)
    if not base.is_dir():
        raise UnwritableOutput(f"{what} {path}: cannot be created, {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UnwritableOutput(f"{what} {path}: cannot be created, {base} is not writable ({_why(base)})")
    return path


def check_writable_file(path: str | os.PathLike[str], what: str = "--out") -> Path:
    """Check that the file ``path`` can be written (created or replaced atomically); nothing is created."""
    path = Path(path)
    if path.is_dir():
        raise UnwritableOutput(f"{what} {path}: is a folder, not a file")
    check_writable_folder(path.parent, what=f"{what} {path}: its folder")
    return path


def _why(path: Path) -> str:
    """Read-only file system or permissions."""
    try:
        if os.statvfs(path).f_flag & os.ST_RDONLY:
            return "read-only file system"
    except (OSError, AttributeError):
        pass
    return "permission denied"


class UnreadableArray(ValueError):
    """A ``.npy`` file that holds no numeric array; ``path`` and ``reason`` as attributes."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path, self.reason = Path(path), reason
        super().__init__(f"{path}: {reason}")


_NPY_MAGIC = b"\x93NUMPY"


def read_npy(path: str | os.PathLike[str]) -> np.ndarray:
    """``np.load`` of a ``.npy`` file that holds plain numbers (never unpickles).

    Raises:
        UnreadableArray: naming the file: not a ``.npy`` file at all, Python objects instead of
        numbers, a truncated or malformed array.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(_NPY_MAGIC))
    except OSError as exc:
        raise UnreadableArray(path, f"cannot be read ({exc.strerror or exc})") from exc
    if head != _NPY_MAGIC:
        what = "the file is empty" if not head else "no NumPy header: not a .npy file"
        raise UnreadableArray(path, f"not a readable .npy array ({what})")
    try:
        arr = np.load(path, allow_pickle=False)
    except ValueError as exc:
        if "pickled" in str(exc) or "allow_pickle" in str(exc):
            raise UnreadableArray(path, "not a readable .npy array (it holds pickled Python objects, not numbers)") \
                from exc
        raise UnreadableArray(path, f"not a readable .npy array (malformed: {exc})") from exc
    except (OSError, EOFError) as exc:
        raise UnreadableArray(path, f"not a readable .npy array (truncated or malformed: {exc})") from exc
    if not isinstance(arr, np.ndarray):
        raise UnreadableArray(path, "not a readable .npy array (not a single array)")
    if arr.dtype.hasobject or arr.dtype.fields is not None:
        raise UnreadableArray(path, f"not a readable .npy array (dtype {arr.dtype}, not plain numbers)")
    return arr


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, +-inf) replaced by ``None``: strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (np.floating, np.integer)):
        return json_safe(value.item())
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def dumps_strict(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` that never writes ``NaN`` / ``Infinity`` (they become ``null``)."""
    return json.dumps(json_safe(obj), allow_nan=False, **kwargs)
