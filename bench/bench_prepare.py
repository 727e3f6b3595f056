"""Benchmark: end-to-end dataset preparation throughput (views written per second).

Run from the repository root: ``.venv/bin/python bench/bench_prepare.py``. Prepares procedural
chairs (generation, normalisation, pose sampling, rendering RGBA + centred depth + mask,
PNG/NPY encoding, atomic writes, JSON) at 64 and 128 px with 1 and 2 worker processes, side
by side in one run, and writes ``bench/results/prepare.md``. Each configuration runs twice in
fresh folders; the table gives the faster run (start-up of the worker processes included).
"""

from __future__ import annotations

import datetime
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from anerf.data.prepare import PrepareOptions, procedural_sources  # noqa: E402
from anerf.data.prepare_collection import prepare_collection  # noqa: E402

CHAIRS = 40
VIEWS = 16
REPEATS = 2


def _run(resolution: int, workers: int) -> float:
    best = float("inf")
    for _ in range(REPEATS):
        out = Path(tempfile.mkdtemp(prefix="anerf_bench_prepare_"))
        try:
            t0 = time.perf_counter()
            index = prepare_collection(procedural_sources(CHAIRS), out,
                                       PrepareOptions(views=VIEWS, resolution=resolution, sampler="hemisphere"),
                                       workers=workers, show_progress=False)
            best = min(best, time.perf_counter() - t0)
            assert len(index["objects"]) == CHAIRS, index["failed"]
        finally:
            shutil.rmtree(out, ignore_errors=True)
    return best


def main() -> None:
    t_start = time.perf_counter()
    rows = []
    for res in (64, 128):
        times = {w: _run(res, w) for w in (1, 2)}
        total = CHAIRS * VIEWS
        rows.append(f"| {res} | {total / times[1]:.1f} | {total / times[2]:.1f} | {times[1] / times[2]:.2f} |")
        print(rows[-1], flush=True)
    text = "\n".join([
        "# Dataset preparation throughput",
        "",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {platform.machine()}, {os.cpu_count()} CPU cores, PYOPENGL_PLATFORM={os.environ.get('PYOPENGL_PLATFORM')}",
        f"- work: {CHAIRS} procedural chairs x {VIEWS} views, hemisphere sampler, RGBA PNG + float32 depth + mask;",
        f"  best of {REPEATS} runs per configuration, wall time including worker start-up",
        "",
        "| size (px) | 1 worker (views/s) | 2 workers (views/s) | speed-up |",
        "|---:|---:|---:|---:|",
        *rows,
        "",
        "llvmpipe already rasterises with several threads, so on a 2-core machine a second worker",
        "process mostly competes with it; each worker also pays ~4 s of start-up (imports, GL probe,",
        "MSAA offset measurement). Use --workers > 1 for large collections on machines with more cores.",
        "",
        f"Benchmark wall time: {time.perf_counter() - t_start:.0f} s.",
        "",
    ])
    out = ROOT / "bench" / "results" / "prepare.md"
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
