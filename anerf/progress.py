"""Progress of long loops: a tqdm bar on a terminal, a plain line every few seconds in a log file.

tqdm redraws its bar with carriage returns; in a file (``anerf fit ... 2> fit.log``, a batch
scheduler's log) that is one huge line, or a wall of ``\\r`` frames. :func:`progress_bar` gives a
tqdm bar when stderr is a terminal and otherwise a :class:`ProgressLines`, with the same calls
(``update``, ``set_postfix``, ``close``, ``with``, iteration) that writes one line at the start,
at most one every ``ANERF_PROGRESS_SECONDS`` seconds (default 5) while it advances, and one at
the end::

    fit: 120/2000 it (6%), 0:15 elapsed, 8.00 it/s, 3:55 left, psnr=22.10, rays_s=8120

Used by ``anerf fit``, ``anerf train``, ``anerf prepare`` and the chair feature space.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Callable, Iterable, Iterator, TextIO

__all__ = ["progress_bar", "ProgressLines", "DEFAULT_INTERVAL", "is_terminal"]

#: seconds between two lines in a log file (``ANERF_PROGRESS_SECONDS`` overrides it)
DEFAULT_INTERVAL = 5.0


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is an interactive terminal (closed or odd streams count as not)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def _interval_from_env() -> float:
    raw = os.environ.get("ANERF_PROGRESS_SECONDS")
    if raw is None or raw.strip() == "":
        return DEFAULT_INTERVAL
    try:
        value = float(raw)
    except ValueError:
        return DEFAULT_INTERVAL
    return value if value >= 0 else DEFAULT_INTERVAL


def _clock_format(seconds: float) -> str:
    seconds = int(max(0.0, seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class ProgressLines:
    """tqdm's interface, written as whole lines at most every ``interval`` seconds (for log files).

    Args:
        iterable: wrapped like ``tqdm(iterable)`` (its ``len`` is the total unless ``total`` is given).
        total: the count at 100 % (``None``: unknown, no percentage or time left).
        initial: the count already done (a resumed run).
        desc, unit: as tqdm's.
        disable: write nothing.
        interval: seconds between lines (default: ``ANERF_PROGRESS_SECONDS`` or 5).
        file: where to write (default: ``sys.stderr`` at the time of each write).
        clock: the time source (tests).
    """

    def __init__(self, iterable: Iterable | None = None, *, total: float | None = None, initial: float = 0,
                 desc: str = "", unit: str = "it", disable: bool = False, interval: float | None = None,
                 file: TextIO | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        if total is None and iterable is not None:
            try:
                total = len(iterable)  # type: ignore[arg-type]
            except TypeError:
                total = None
        self.iterable = iterable
        self.total = total
        self.n = initial
        self.initial = initial
        self.desc = desc
        self.unit = unit
        self.disable = disable
        self.interval = _interval_from_env() if interval is None else float(interval)
        self._file = file
        self._clock = clock
        self._start = clock()
        self._last_write = self._start
        self._dirty = True  # something changed since the last line
        self._postfix = ""
        self._closed = False
        self._write()

    # -------------------------------------------------------------- tqdm's calls
    def update(self, n: float = 1) -> None:
        self.n += n
        self._dirty = True
        if not self.disable and self._clock() - self._last_write >= self.interval:
            self._write()

    def set_postfix(self, ordered_dict: dict | None = None, refresh: bool = True, **kwargs: Any) -> None:  # noqa: ARG002
        items = {**(ordered_dict or {}), **kwargs}
        self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())
        self._dirty = True

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:  # noqa: ARG002
        self.desc = desc or ""

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._dirty:  # the last count and postfix, whatever the interval
            self._write()

    def __enter__(self) -> "ProgressLines":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __iter__(self) -> Iterator:
        if self.iterable is None:
            raise TypeError("ProgressLines was made without an iterable")
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def __len__(self) -> int:
        return int(self.total or 0)

    # -------------------------------------------------------------- the line
    def line(self) -> str:
        """The progress line now (without the newline)."""
        elapsed = self._clock() - self._start
        done = self.n - self.initial
        rate = done / elapsed if elapsed > 0 else None
        n = int(self.n) if float(self.n).is_integer() else round(self.n, 2)
        parts = [f"{n}/{int(self.total)} {self.unit}" if self.total is not None else f"{n} {self.unit}"]
        if self.total:
            parts[0] += f" ({100.0 * self.n / self.total:.0f}%)"
        parts.append(f"{_clock_format(elapsed)} elapsed")
        if rate is not None and done > 0:
            parts.append(f"{rate:.2f} {self.unit}/s" if rate >= 1 else f"{1 / rate:.2f} s/{self.unit}")
            if self.total is not None and self.total > self.n:
                parts.append(f"{_clock_format((self.total - self.n) / rate)} left")
        if self._postfix:
            parts.append(self._postfix)
        return (f"{self.desc}: " if self.desc else "") + ", ".join(parts)

    def _write(self) -> None:
        if self.disable:
            return
        stream = self._file if self._file is not None else sys.stderr
        try:
            stream.write(self.line() + "\n")
            stream.flush()
        except (OSError, ValueError):  # a closed or broken log must not stop the run
            pass
        self._last_write = self._clock()
        self._dirty = False


def progress_bar(iterable: Iterable | None = None, *, total: float | None = None, initial: float = 0,
                 desc: str = "", unit: str = "it", disable: bool = False, file: TextIO | None = None) -> Any:
    """A tqdm bar when ``file`` (default stderr) is a terminal, else :class:`ProgressLines`: the same
    calls either way (``update``, ``set_postfix``, ``close``, ``with``, iteration)."""
    stream = file if file is not None else sys.stderr
    if is_terminal(stream) or disable:
        from tqdm import tqdm

        return tqdm(iterable, total=total, initial=initial, desc=desc, unit=unit, disable=disable, file=file)
    return ProgressLines(iterable, total=total, initial=initial, desc=desc, unit=unit, file=file)
