"""Where a GAN training step's time goes: each row trains ``--iters`` steps of ``anerf train`` (no
evaluation, no checkpoints) under cProfile, and the table lists the functions with the most cumulative
time per step -- the library's phases (G render, D, R1, the real batch) and the torch ops under them.

    .venv/bin/python bench/gan_step_profile.py --data out/gan_quality_v4/chairs \\
        --row "32px=chairs-tiny" --row "64px-patches=chairs-tiny:resolution=64,full_frames=false,patch_size=32,..."

A row is ``NAME=PRESET[:SET,SET,...]`` (``--set`` values of ``anerf train``). Writes
``bench/results/gan_step_profile.md`` (``--out``). Run it alone: the numbers are wall-clock seconds.
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import os
import platform
import pstats
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: the phases worth naming (function name -> label); every other row of the table is a torch op or helper
PHASES = {"discriminator_phase": "D step (real batch, fake render without grad, D, R1, backward)",
          "generator_phase": "G step (render, D, priors, backward)", "render": "G.render",
          "real_batch": "real batch (images, patches)", "r1_penalty": "R1 penalty", "d_call": "D forward",
          "backward": "backward passes"}


def profile_row(data: Path, preset: str, sets: list[str], iters: int) -> tuple[float, pstats.Stats]:
    """Seconds per step of ``iters`` steps and the profile of those steps alone: the profiler runs only inside
    the trainer's phases (``GanSteps.discriminator_phase`` / ``generator_phase``), so the run's setup (data,
    pose bank, model building) and its logging stay out."""
    from anerf.cli import main
    from anerf.train.gan_steps import GanSteps

    prof, spent = cProfile.Profile(), [0.0]
    originals = {name: getattr(GanSteps, name) for name in ("discriminator_phase", "generator_phase")}

    def profiled(fn):
        def wrapper(*a, **k):
            t0 = time.perf_counter()
            prof.enable()
            try:
                return fn(*a, **k)
            finally:
                prof.disable()
                spent[0] += time.perf_counter() - t0
        return wrapper

    with tempfile.TemporaryDirectory() as tmp:
        base = ["train", str(data), "--preset", preset, "--eval-every", "0", "--quiet"]
        for s in sets:
            base += ["--set", s]
        base += ["--set", "checkpoint_every=100000", "--set", "sample_every=100000", "--set", "log_every=100000"]
        main([*base, "--out", str(Path(tmp) / "warm"), "--iters", "5"])  # imports, caches, allocator
        for name, fn in originals.items():
            setattr(GanSteps, name, profiled(fn))
        try:
            main([*base, "--out", str(Path(tmp) / "run"), "--iters", str(iters)])
        finally:
            for name, fn in originals.items():
                setattr(GanSteps, name, fn)
    return spent[0], pstats.Stats(prof)


def top_functions(stats: pstats.Stats, iters: int, n: int) -> list[tuple[str, float, float]]:
    """``(function, cumulative s / step, own s / step)`` of the ``n`` functions with the most cumulative time
    inside the training steps (below ``run_steps``' phases)."""
    rows = []
    for (file, line, name), (_, _, own, cum, _) in stats.stats.items():  # type: ignore[attr-defined]
        where = Path(file).name if file not in ("~",) else ""
        label = f"{name} ({where}:{line})" if where else name
        rows.append((label, cum / iters, own / iters, name))
    phases = [r for r in rows if r[3] in PHASES]
    ops = sorted((r for r in rows if "torch" in r[0] or r[0].startswith("<")), key=lambda r: -r[2])[:n]
    phases = sorted(phases, key=lambda r: -r[1])[:n]
    return [(r[0], r[1], r[2]) for r in phases], [(r[0], r[1], r[2]) for r in ops]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="a prepared collection")
    p.add_argument("--row", action="append", required=True, help="NAME=PRESET[:SET,SET,...]")
    p.add_argument("--iters", type=int, default=40)
    p.add_argument("--top", type=int, default=12)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "gan_step_profile.md")
    args = p.parse_args(argv)
    lines = ["# Where a GAN training step's time goes (`bench/gan_step_profile.py`)", "",
             f"- date: {datetime.date.today()}; machine: {platform.machine()}, {os.cpu_count()} cores; "
             f"{args.iters} profiled steps per row after a 5-step warm-up run; cProfile (its overhead is in every "
             "row alike), inside the D and G phases only (setup and logging excluded)", f"- command: `python bench/gan_step_profile.py {' '.join(sys.argv[1:] if argv is None else argv)}`",
             ""]
    summary = []
    for spec in args.row:
        name, _, rest = spec.partition("=")
        preset, _, sets = rest.partition(":")
        sets = [s for s in sets.split(",") if s]
        seconds, stats = profile_row(args.data, preset, sets, args.iters)
        phases, ops = top_functions(stats, args.iters, args.top)
        summary.append((name, preset, sets, seconds / args.iters))
        lines += [f"## {name}: `{preset}` {' '.join('--set ' + s for s in sets)}", "",
                  f"{seconds / args.iters:.3f} s per step in the D and G phases (profiled)", "",
                  "| phase | cumulative s / step |", "|---|---:|"]
        lines += [f"| {label} | {cum:.4f} |" for label, cum, _ in phases]
        lines += ["", "| torch op / builtin | own s / step | cumulative s / step |", "|---|---:|---:|"]
        lines += [f"| `{label}` | {own:.4f} | {cum:.4f} |" for label, cum, own in ops]
        lines.append("")
        print(f"[gan_step_profile] {name}: {seconds / args.iters:.3f} s / step", flush=True)
    lines[5:5] = ["| row | s / step (profiled) |", "|---|---:|", *[f"| {n} | {s:.3f} |" for n, _, _, s in summary], ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"[gan_step_profile] -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
