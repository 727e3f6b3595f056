"""The run folder of ``anerf fit`` and ``anerf train``: one implementation for both trainers.

``RUN/`` holds ``config.json`` (the run's config, the values derived from the data, the data's path
and a fingerprint of it), ``metrics.jsonl`` (one line per logged step), ``checkpoints/latest.pt`` and
``best.pt`` (atomic) and the trainer's pictures. :class:`RunFolder` owns all of that:

* **before any work** (:meth:`RunFolder.check`): the folder can be written (a symbolic link to nothing
  is named); it is new, empty, or a run of the same trainer, and not inside the data; a foreign
  ``config.json`` or an unrelated folder is refused; a run with another config is refused, naming the
  fields -- except the **budget** fields (:data:`BUDGET_FIELDS`): a finished run is extended by a rerun
  with a larger ``--iters`` / ``--minutes``; a run started on other data is refused (the path here, the
  data's fingerprint in :meth:`RunFolder.check_data` once the data is loaded). A refusal leaves the
  folder untouched;
* :meth:`RunFolder.start` takes the folder's lock (one writer per run folder: a second process is
  refused, naming the first's PID; :mod:`anerf.train.run_lock`), writes ``config.json`` and removes the
  temporary files of writes a kill interrupted; :meth:`RunFolder.release` gives the lock back at the
  end; :meth:`RunFolder.resume` loads the latest intact checkpoint (an unreadable ``latest.pt``: ``best.pt``,
  with a warning) and cuts ``metrics.jsonl`` back to its step, so a resumed run logs every step once;
* :meth:`RunFolder.log`, :meth:`RunFolder.save`: rank 0 writes, the other ranks do not; records are strict
  JSON (NaN / inf as ``null``), and a state holding NaN / inf is never saved;
* :meth:`RunFolder.keep_going`: rank 0's decision to go on (its clock, its signals) for every rank;
* :func:`stop_on_signals`: SIGINT / SIGTERM ask the loop to checkpoint and stop (a second one
  interrupts at once); :attr:`StopRequest.exit_code` is the shell's ``128 + signal`` (130, 143);
* :func:`progress_total`: the bar's total (none for a time budget);
* TensorBoard (``tensorboard``: on by default when the package is importable): rank 0 writes event
  files into the run folder beside ``metrics.jsonl`` -- every numeric field of each :meth:`RunFolder.log`
  record as a scalar, and the pictures the trainer passes to :meth:`RunFolder.log_image`. A resumed run
  purges the events after its checkpoint's step (TensorBoard's ``purge_step``), as ``metrics.jsonl`` is
  cut back, so every step shows once.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import os
import signal
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from anerf.io import (UnwritableOutput, atomic_write_bytes, atomic_write_json, check_writable_file,
                      check_writable_folder, dumps_strict, remove_stale_temporaries)
from anerf.train.run_lock import LOCK_NAME, acquire_run_lock, release_run_lock

__all__ = ["BUDGET_FIELDS", "RunFolderError", "RunFolder", "StopRequest", "stop_on_signals", "progress_total",
           "config_differences", "tensorboard_available", "EVENT_FILE_GLOB"]

#: the names of TensorBoard's event files (written into the run folder itself)
EVENT_FILE_GLOB = "events.out.tfevents.*"


def tensorboard_available() -> bool:
    """Whether the ``tensorboard`` package (which ``torch.utils.tensorboard`` writes with) is installed."""
    return importlib.util.find_spec("tensorboard") is not None

#: config fields that bound the run's length only: changing them resumes (extends) the run
BUDGET_FIELDS = ("iters", "minutes")

#: what ``config.json``'s ``kind`` says for each trainer, and the command that writes it
KINDS = {"fit": "anerf fit", "gan": "anerf train"}

#: sub-folders a run writes; a folder holding only these, empty, counts as empty
_RUN_SUBFOLDERS = ("checkpoints", "samples", "renders")


class RunFolderError(ValueError):
    """The run folder cannot be used for this run (checked before any work; the folder is untouched)."""


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _plain(value: Any) -> Any:
    """JSON round trip (tuples become lists), so configs compare as ``config.json`` holds them."""
    return json.loads(json.dumps(value))


def config_differences(new: dict[str, Any], old: dict[str, Any], ignore: tuple[str, ...] = BUDGET_FIELDS
                       ) -> list[str]:
    """Dotted names of the fields where two config dicts differ, ``ignore`` left out."""
    a, b = _flatten(_plain(new)), _flatten(_plain(old))
    return [k for k in sorted(set(a) | set(b)) if k not in ignore and a.get(k, "<absent>") != b.get(k, "<absent>")]


def _same_path(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def _check_not_inside_data(out: Path, data_path: str | os.PathLike[str]) -> None:
    """A run folder inside its data folder would be read back as data (an image folder's images)."""
    data = Path(os.path.realpath(data_path))
    if not data.exists():
        return  # the data's own check names it
    if not data.is_dir():
        data = data.parent  # a transforms file: the folder it reads from
    where = Path(os.path.realpath(out))
    if where == data or data in where.parents:
        raise RunFolderError(f"--out {out} is inside the data folder {data_path}: the run's files would be read as "
                             "data; use an --out outside it")


@dataclass
class StopRequest:
    """Set by SIGINT / SIGTERM: the signal's number (``None``: no stop asked)."""

    signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        """The shell's status of a process the signal stopped: ``128 + signum`` (SIGINT 130, SIGTERM 143)."""
        return 0 if self.signum is None else 128 + int(self.signum)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """SIGINT / SIGTERM set the yielded :class:`StopRequest`; the loop checkpoints and returns. A second
    signal raises ``KeyboardInterrupt`` at once. The previous handlers come back on exit (in a thread
    other than the main one no handler is installed)."""
    stop = StopRequest()

    def handler(signum, frame):  # noqa: ARG001
        if stop.requested:
            raise KeyboardInterrupt(f"second {signal.Signals(signum).name}: stopping without a checkpoint")
        stop.signum = signum

    previous = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    except ValueError:  # not the main thread: no handlers
        for sig, h in previous.items():
            signal.signal(sig, h)
        previous = {}
    try:
        yield stop
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def progress_total(config: Any) -> int | None:
    """The progress bar's total: the iterations, or none when only a time budget bounds the run."""
    return config.iters


class RunFolder:
    """One run folder (``kind`` ``"fit"`` or ``"gan"``) as a trainer uses it; see the module docstring.

    Args:
        out: the folder.
        kind: the trainer (``config.json``'s ``kind``).
        from_dict: rebuilds the trainer's config from ``config.json``'s ``config`` (fills defaults).
        dist_info: a :class:`~anerf.train.distributed.DistInfo`; only its rank 0 writes.
        tensorboard: write TensorBoard event files (``None``: when the ``tensorboard`` package is
            installed; ``True`` without it: :class:`RunFolderError` from :meth:`check`).
    """

    def __init__(self, out: str | os.PathLike[str], kind: str, from_dict: Callable[[dict], Any],
                 dist_info: Any = None, tensorboard: bool | None = None) -> None:
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {sorted(KINDS)}, got {kind!r}")
        self.out = Path(out)
        self.kind = kind
        self.from_dict = from_dict
        self.info = dist_info
        self.main = dist_info is None or dist_info.is_main
        self.config_path = self.out / "config.json"
        self.checkpoints = self.out / "checkpoints"
        self.metrics_path = self.out / "metrics.jsonl"
        self.saved: dict[str, Any] | None = None  # config.json of the run being resumed
        self.tensorboard_asked = tensorboard
        self.tensorboard = tensorboard_available() if tensorboard is None else bool(tensorboard)
        self._writer: Any = None  # torch.utils.tensorboard.SummaryWriter, opened by resume()
        self._images_written: set[tuple[str, int]] = set()

    # ------------------------------------------------------------------ checks (nothing written)
    def check(self, config: Any, data_path: str | os.PathLike[str]) -> None:
        """Check the folder before any work: writable, ours, not inside the data, the same config (budget
        aside) and data path.

        Raises:
            RunFolderError: naming the folder and what is wrong (``--out`` for the CLI).
        """
        self._check(config, data_path)

    def release(self) -> None:
        """Give the run folder's lock back (the trainer's last act; a process that dies drops it too)."""
        if self.main:
            release_run_lock(self.out)

    def _check(self, config: Any, data_path: str | os.PathLike[str]) -> None:
        out = self.out
        _check_not_inside_data(out, data_path)
        if self.tensorboard_asked and not tensorboard_available():
            raise RunFolderError("TensorBoard logging was asked for but the tensorboard package is not installed "
                                 "(pip install 'anerf[tensorboard]', or --no-tensorboard)")
        try:
            check_writable_folder(out)
            if out.is_dir():
                for sub in _RUN_SUBFOLDERS:
                    if (out / sub).exists():
                        check_writable_folder(out / sub, what=f"--out {out}: its")
                for f in (self.config_path, self.metrics_path):
                    if f.exists():
                        check_writable_file(f, what=f"--out {out}: its")
                        if not os.access(f, os.R_OK):
                            raise UnwritableOutput(f"--out {out}: its {f.name} is not readable")
        except UnwritableOutput as exc:
            raise RunFolderError(str(exc)) from None
        if not self.config_path.is_file():
            self._check_no_foreign_content()
            return
        saved = self._read_config()
        self._check_config(saved, config)
        if saved.get("data") is not None and not _same_path(saved["data"], data_path):
            raise RunFolderError(f"{out} holds a run on other data ({saved['data']}, not {data_path}); resume it "
                                 "with the same data, or use another --out")
        self.saved = saved

    def _check_no_foreign_content(self) -> None:
        """A folder without ``config.json`` must be empty (or hold only empty run sub-folders)."""
        if not self.out.is_dir():
            return
        entries = sorted(p.name for p in self.out.iterdir() if p.name != LOCK_NAME)
        foreign = [n for n in entries if not (n in _RUN_SUBFOLDERS and (self.out / n).is_dir()
                                              and not any((self.out / n).iterdir()))]
        if foreign:
            shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
            raise RunFolderError(f"{self.out} is not a run folder (no config.json) and is not empty (it holds "
                                 f"{shown}); use a new or empty --out")

    def _read_config(self) -> dict[str, Any]:
        path, cmd = self.config_path, KINDS[self.kind]
        try:
            saved = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RunFolderError(f"{path} is not a run's config.json ({type(exc).__name__}: {exc}); this folder "
                                 f"was not written by {cmd}: use another --out") from None
        if not isinstance(saved, dict) or not isinstance(saved.get("config"), dict):
            raise RunFolderError(f"{path} was not written by anerf fit or anerf train (no 'config' section); "
                                 "use another --out")
        kind = saved.get("kind", "fit" if "derived" in saved else None)  # fit runs wrote no kind before
        if kind != self.kind:
            other = KINDS.get(kind)
            raise RunFolderError(f"{self.out} holds " + (f"an {other} run" if other else f"a run of kind {kind!r}")
                                 + f", not an {cmd} run; use another --out")
        return saved

    def _check_config(self, saved: dict[str, Any], config: Any) -> None:
        try:
            old = self.from_dict(saved["config"]).to_dict()
        except (TypeError, ValueError, KeyError) as exc:
            raise RunFolderError(f"{self.config_path}: its config cannot be read ({exc}); written by another "
                                 "version? Use another --out") from None
        diff = config_differences(config.to_dict(), old)
        if diff:
            raise RunFolderError(f"{self.out} holds a run with another config (differs in: {', '.join(diff)}); "
                                 "use the same options to resume (a larger --iters / --minutes extends it), or "
                                 "another --out")

    def check_data(self, fingerprint: dict[str, Any]) -> None:
        """Refuse a resume whose data no longer looks like the run's (image counts, sizes, ...)."""
        if self.saved is None:
            return
        old = self.saved.get("data_fingerprint")
        if old is None:
            return  # written before fingerprints
        new = _plain(fingerprint)
        if old != new:
            keys = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
            what = ", ".join(f"{k} {old.get(k)!r} then, {new.get(k)!r} now" for k in keys[:4])
            raise RunFolderError(f"{self.out} holds a run on other data: {self.saved.get('data')} has changed since "
                                 f"({what}); use another --out")

    # ------------------------------------------------------------------ writes (rank 0)
    def start(self, record: dict[str, Any], fingerprint: dict[str, Any] | None = None) -> None:
        """Take the folder's lock (one writer per run folder: :mod:`anerf.train.run_lock`), then write
        ``config.json`` (``kind``, the record, the fingerprint) and clear stale temporary files.

        Raises:
            anerf.train.run_lock.RunFolderBusy: another process holds the lock (named by its PID); nothing written.
        """
        if not self.main:
            return
        acquire_run_lock(self.out)  # the first write: a refusal before it leaves nothing behind
        if self.saved is not None:
            remove_stale_temporaries(self.out)
        content = {"kind": self.kind, **record}
        if fingerprint is not None:
            content["data_fingerprint"] = _plain(fingerprint)
        atomic_write_json(self.config_path, content)
        self.checkpoints.mkdir(parents=True, exist_ok=True)

    def resume(self) -> dict[str, Any] | None:
        """The latest intact checkpoint's state (``None`` for a new run); ``metrics.jsonl`` is cut back to its
        step."""
        from anerf.train.checkpoints import UnreadableCheckpoint, load_intact_checkpoint

        try:  # an unreadable latest.pt (a full disk, a copy cut short): best.pt, with a warning naming it
            found = load_intact_checkpoint(self.checkpoints, ("latest", "best"))
        except UnreadableCheckpoint as exc:
            raise RunFolderError(f"{exc}: cannot resume {self.out} (remove {self.checkpoints} to start the run "
                                 "over, or use another --out)") from None
        state = None if found is None else found[1]
        if self.main:
            self._cut_metrics(None if state is None else int(state["step"]))
            self._open_events(None if state is None else int(state["step"]))
        return state

    def _open_events(self, step: int | None) -> None:
        """Open the TensorBoard writer; over earlier event files, purge the steps after ``step``."""
        if not self.tensorboard or self._writer is not None:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except Exception as exc:  # noqa: BLE001 -- a broken install must not stop the run
            if self.tensorboard_asked:
                raise RunFolderError(f"TensorBoard logging was asked for but cannot start: {exc}") from None
            warnings.warn(f"TensorBoard logging off: torch.utils.tensorboard does not import ({exc})", stacklevel=2)
            self.tensorboard = False
            return
        earlier = any(self.out.glob(EVENT_FILE_GLOB))
        # purge_step: TensorBoard drops the earlier files' events at steps >= it (those after the checkpoint)
        purge = (0 if step is None else step + 1) if earlier else None
        self._writer = SummaryWriter(log_dir=str(self.out), purge_step=purge, flush_secs=10)

    def _cut_metrics(self, step: int | None) -> None:
        """Keep the records up to ``step`` (none without a checkpoint); a torn last line goes too."""
        if not self.metrics_path.is_file():
            return
        lines = self.metrics_path.read_text().splitlines(keepends=True)
        keep = []
        for line in lines:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if step is not None and isinstance(rec, dict) and isinstance(rec.get("step"), int) and rec["step"] <= step:
                keep.append(line if line.endswith("\n") else line + "\n")
        if keep != lines:
            atomic_write_bytes(self.metrics_path, "".join(keep).encode())

    def log(self, record: dict[str, Any]) -> None:
        """Append one record to ``metrics.jsonl`` (rank 0)."""
        if not self.main:
            return
        with self.metrics_path.open("a") as fh:
            fh.write(dumps_strict(record) + "\n")  # NaN / inf as null: every line is JSON
        if self._writer is not None and isinstance(record.get("step"), int):
            for key, value in record.items():
                if key != "step" and isinstance(value, (int, float)) and not isinstance(value, bool) \
                        and math.isfinite(value):
                    self._writer.add_scalar(key, value, record["step"])
            self._writer.flush()  # an event is on disk once its metrics.jsonl line is

    def log_image(self, tag: str, image: Any, step: int) -> None:
        """One picture ``(H, W, C)`` (floats in [0, 1] or uint8) into TensorBoard at ``step`` (rank 0;
        once per tag and step)."""
        if self._writer is None or (tag, int(step)) in self._images_written:
            return
        import numpy as np

        arr = np.asarray(image)
        if arr.dtype != np.uint8:
            arr = (np.clip(arr.astype(np.float32), 0.0, 1.0) * 255 + 0.5).astype(np.uint8)
        if arr.ndim == 2:
            arr = arr[..., None]
        if arr.shape[-1] == 1:
            arr = np.repeat(arr, 3, axis=-1)
        self._writer.add_image(tag, arr, int(step), dataformats="HWC")
        self._writer.flush()
        self._images_written.add((tag, int(step)))

    def close(self) -> None:
        """Close the TensorBoard writer (its events are flushed at every log already)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def save(self, state: dict[str, Any], best: bool = False) -> None:
        """``checkpoints/latest.pt`` (and ``best.pt``), atomically (rank 0); a state holding NaN / inf tensors
        is refused (``NonFiniteTraining``), never written."""
        if not self.main:
            return
        from anerf.train.checkpoints import save_checkpoint
        from anerf.train.divergence import NonFiniteTraining, nonfinite_entries

        bad = nonfinite_entries(state)
        if bad:  # the last finite checkpoint stays
            raise NonFiniteTraining(f"training diverged at step {state.get('step')}: the state to save holds NaN / "
                                    f"inf ({', '.join(bad[:4])}{' ...' if len(bad) > 4 else ''}); not saved, "
                                    f"{self.checkpoints / 'latest.pt'} keeps the last finite state; lower the "
                                    "learning rates and start again in a new --out")
        save_checkpoint(self.checkpoints, state, best=best)

    # ------------------------------------------------------------------ every rank
    def from_rank0(self, value: float) -> float:
        """Rank 0's ``value`` on every rank (e.g. its clock, where a setting follows the training time)."""
        info = self.info
        if info is None or not info.enabled:
            return value
        import torch

        t = torch.tensor([float(value)], dtype=torch.float64, device=info.device)
        torch.distributed.broadcast(t, src=0)
        return float(t.item())

    def keep_going(self, flag: bool) -> bool:
        """Rank 0's ``flag`` on every rank (its clock and its signals decide), so all stop at the same step."""
        info = self.info
        if info is None or not info.enabled:
            return flag
        import torch

        t = torch.tensor([float(flag)], device=info.device)  # on the device: NCCL has no CPU tensors
        torch.distributed.broadcast(t, src=0)
        return bool(t.item())
