"""Prepare a collection: every mesh source in its own dataset folder, the run's ``prepare.json``, the ``index.json``.

One object's dataset (its views, transforms files and manifest) is written by
:func:`anerf.data.prepare.prepare_object`; :func:`prepare_collection` runs it over a folder of meshes
or N procedural chairs, in worker processes (spawned, each with its own renderer; they end with
their parent) or in this one. ``prepare.json`` records the options and the sources: a resumed run
with different options is refused, and finished objects are skipped, so a killed run resumes where
it stopped. ``index.json`` lists the objects prepared and those that failed.
"""

from __future__ import annotations

import re
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Callable, Iterable

from anerf.data.prepare import (DATASET_FORMAT, DEMO_CHAIRS, SPLITS, TOOL_VERSION, MeshSource, PrepareOptions,
                                demo_chair_options, prepare_object, procedural_sources)
from anerf.io import atomic_write_bytes, atomic_write_json, remove_stale_temporaries

__all__ = ["prepare_collection", "prepare_demo_chairs"]


#: the files of one object's dataset, relative to its folder (what :func:`prepare_object` writes)
_OBJECT_FILE = re.compile(r"transforms(_(train|val|test))?\.json|manifest\.json"
                          r"|(train|val|test)/r_\d+(_depth|_mask)?\.(png|npy)")
#: the files of the collection itself
_COLLECTION_FILES = ("prepare.json", "index.json")


def _check_ours(out: Path, record: Path) -> None:
    """``out`` must be empty or hold our ``prepare.json``: a user's folder (a dataset, a thesis) is never written
    into. Raises ``ValueError`` naming the folder and what it holds."""
    if record.is_file():
        try:
            import json

            ours = str(json.loads(record.read_text()).get("tool_version", "")).startswith("anerf-prepare")
        except (OSError, UnicodeDecodeError, ValueError, AttributeError):
            ours = False
        if ours:
            return
        raise ValueError(f"{record} was not written by anerf prepare (no 'tool_version' of it); use a new or "
                         "empty --out")
    entries = sorted(p.name for p in out.iterdir())
    if entries:
        shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
        raise ValueError(f"--out {out} is not a folder of anerf prepare (no prepare.json) and is not empty (it holds "
                         f"{shown}); use a new or empty --out")


def _written_here(out: Path, sources: list[MeshSource], single_object_layout: bool) -> Callable[[Path], bool]:
    """Whether a file under ``out`` is one this run writes (the temporaries a kill left of those are removed)."""
    ids = {s.id for s in sources}

    def accept(target: Path) -> bool:
        try:
            rel = target.relative_to(out).as_posix()
        except ValueError:
            return False
        if rel in _COLLECTION_FILES:
            return True
        if single_object_layout:
            return _OBJECT_FILE.fullmatch(rel) is not None
        first, _, rest = rel.partition("/")
        return first in ids and _OBJECT_FILE.fullmatch(rest) is not None

    return accept


def _check_options(out: Path, options: PrepareOptions, sources: Iterable[MeshSource]) -> None:
    sources = list(sources)
    record = {"tool_version": TOOL_VERSION, "options": options.to_dict(),
              "sources": [s.describe() | {"id": s.id} for s in sources]}
    path = out / "prepare.json"
    _check_ours(out, path)
    if path.is_file():
        import json

        old = json.loads(path.read_text())
        old_format = str(old.get("tool_version", "")).rpartition("(format ")[2].rstrip(")")
        # finished objects of an older format stay as they are (skipped, still readable); half-written
        # ones would mix depth units and file names in one object
        half = [f for f in [out, *(out / s.id for s in sources)]
                if any((f / split).is_dir() for split in SPLITS) and not (f / "manifest.json").is_file()]
        if old_format != str(DATASET_FORMAT) and half:
            raise ValueError(f"{out} holds unfinished objects of dataset format {old_format or '?'} "
                             f"({old.get('tool_version')}; first: {half[0]}), this is format {DATASET_FORMAT} "
                             "(depth units, file names); finish them with that version or use another --out")
        if old.get("options") != record["options"]:
            diff = sorted(k for k in set(old.get("options", {})) | set(record["options"])
                          if old.get("options", {}).get(k) != record["options"].get(k))
            raise ValueError(f"{out} was prepared with other options (differ: {', '.join(diff)}); "
                             "use the same options to resume, or another --out")
    atomic_write_json(path, record)


def _die_with_parent(parent_pid: int) -> None:
    """Initializer of the worker processes: they end when the parent does, even on ``kill -9``.

    Linux: ``PR_SET_PDEATHSIG`` (SIGKILL when the parent dies); everywhere: a thread that watches
    the parent's pid (the executor's own watch only notices between tasks, a render takes seconds).
    """
    import os
    import signal
    import threading

    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:  # the parent died before the call above
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _prepare_worker(source: MeshSource, out_dir: str, options: PrepareOptions) -> dict[str, Any]:
    try:
        return prepare_object(source, out_dir, options)
    except Exception as exc:  # noqa: BLE001 - report, the other objects go on
        return {"id": source.id, "source": source.describe(), "status": "failed",
                "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def prepare_collection(
    sources: list[MeshSource],
    out: str | Path,
    options: PrepareOptions,
    workers: int = 1,
    single_object_layout: bool = False,
    show_progress: bool = True,
    credits: dict[str, dict[str, Any]] | None = None,
    credits_file: Path | None = None,
) -> dict[str, Any]:
    """Prepare every source under ``out``; returns (and writes) the index.

    Args:
        sources: the objects.
        out: output folder; each object goes to ``out/<id>`` unless ``single_object_layout``
            (one source written straight into ``out``).
        options: dataset options.
        workers: processes rendering objects in parallel (each has its own GL context).
        single_object_layout: write a single source directly into ``out`` (no index).
        show_progress: a progress bar (plain lines in a log file) over views (one object) or objects (a collection).
        credits: object id -> its creator / licence record (from an ``import-meshes`` folder), kept in
            ``index.json`` for the objects prepared; ``credits_file``: a ``CREDITS.md`` copied into ``out``.

    Returns:
        ``{"objects": [...], "failed": [...], "seconds": ...}`` -- also ``out/index.json`` for
        collections.
    """
    from anerf.progress import progress_bar

    from anerf.data.render import ensure_gl_platform

    options.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if single_object_layout and len(sources) != 1:
        raise ValueError("single_object_layout needs exactly one source")
    _check_options(out, options, sources)
    # half-written files of a killed run (resuming: nobody else writes here), ours only
    remove_stale_temporaries(out, targets=_written_here(out, sources, single_object_layout))
    ensure_gl_platform()  # pick EGL / OSMesa once; worker processes inherit the choice
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    if single_object_layout:
        with progress_bar(total=options.views, desc=sources[0].id, unit="view", disable=not show_progress) as bar:
            results.append(prepare_object(sources[0], out, options, progress=bar.update))
    elif workers <= 1:
        for source in progress_bar(sources, desc="objects", unit="obj", disable=not show_progress):
            results.append(_prepare_worker(source, str(out / source.id), options))
    else:
        import multiprocessing as mp

        # spawn: a forked child must not inherit the parent's GL state
        import os

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                 initializer=_die_with_parent, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(_prepare_worker, s, str(out / s.id), options) for s in sources]
            for fut in progress_bar(as_completed(futures), total=len(futures), desc="objects", unit="obj",
                            disable=not show_progress):
                results.append(fut.result())
        order = {s.id: i for i, s in enumerate(sources)}
        results.sort(key=lambda r: order[r["id"]])

    failed = [{k: r[k] for k in ("id", "source", "error") if k in r} for r in results if r["status"] == "failed"]
    index = {
        "tool_version": TOOL_VERSION,
        "objects": [{"id": r["id"], "path": "." if single_object_layout else r["id"], "status": "ok",
                     "source": r["source"]} for r in results if r["status"] in ("ok", "skipped")],
        "failed": failed,
        "seconds": time.perf_counter() - t0,
        "views_rendered": int(sum(r.get("views_rendered", 0) for r in results)),
    }
    if credits:
        index["credits"] = {s.id: credits[s.id] for s in sources if s.id in credits}
    if credits_file is not None:  # the licences of imported meshes travel with every collection made of them
        atomic_write_bytes(out / "CREDITS.md", Path(credits_file).read_bytes())
    if not single_object_layout:
        atomic_write_json(out / "index.json", index)
    return index


def prepare_demo_chairs(out: str | Path, workers: int = 2, show_progress: bool = False) -> Path:
    """The demo's collection (:data:`DEMO_CHAIRS` procedural chairs, :func:`demo_chair_options`) in ``out``;
    a finished one (its ``index.json``) is reused as it is. Returns ``out``."""
    out = Path(out)
    if not (out / "index.json").is_file():
        prepare_collection(procedural_sources(DEMO_CHAIRS), out, demo_chair_options(), workers=workers,
                           show_progress=show_progress)
    return out
