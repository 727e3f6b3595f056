"""Grid encoding on the CPU: the numba kernels (anerf.models.kernels.grid_cpu) against the PyTorch path.

Two measurements on the lego 200 px scene with the ``grid`` preset, side by side in one process
(blocks of steps alternate between the backends, so both see the same machine load):

* the encoding alone, forward and forward + backward, on the samples of one training batch
  (the points the occupancy grid keeps along the preset's 2048 training rays, in ray order);
* whole training steps (occupancy update, marching, field, compositing, backward, Adam).

Writes ``bench/results/grid_backend.md`` (``--out``). Usage::

    .venv/bin/python bench/grid_backend.py [--threads 1 2] [--steps 600] [--data DIR] [--set KEY=VALUE ...]

The preset's encoding in a box is TensoRF's vector-matrix factors since 2026-12-22; ``grid_backend.md`` holds
the hash grids (``--set grid.encoding=hash``), ``grid_backend_vm.md`` the factors.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from anerf.config import apply_overrides, fit_preset
from anerf.data.scene_data import load_scene_data
from anerf.models.kernels import grid_cpu
from anerf.models.nerf_model import NeRFModel
from anerf.train.fit import derive_settings

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "nerf_synthetic_lego_200"
BACKENDS = ("auto", "torch")  # auto: the numba kernels


def measure(data_dir: Path, threads: int, steps: int, block: int = 20, warmup: int = 300,
            overrides: list[str] | None = None) -> dict:
    torch.set_num_threads(threads)
    data, background = load_scene_data(data_dir)
    cfg = fit_preset("grid")
    apply_overrides(cfg, overrides or [])
    derived = derive_settings(cfg, data)
    model = NeRFModel.from_settings(cfg, derived, data)
    origins, dirs, near, far = data.rays(data.train)
    target = background.composite_targets(data.train_rgb).reshape(-1, 3)
    gen = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(model.param_groups(cfg), eps=cfg.adam_eps, betas=cfg.adam_betas)
    white = torch.ones(3)
    enc = model.field.encoding
    step_s = {b: [] for b in BACKENDS}
    for i in range(warmup + steps):
        backend = BACKENDS[(i // block) % 2]
        enc.backend = backend
        t0 = time.perf_counter()
        model.occupancy.update(lambda x: model.field.density(x) * derived.step_size, i, generator=gen,
                               update_every=cfg.occupancy.update_every)
        idx = torch.randint(0, origins.shape[0], (cfg.rays_per_batch,), generator=gen)
        out = model.render(origins[idx], dirs[idx], near[idx], far[idx], white, generator=gen, training=True)
        loss = ((out["rgb"] - target[idx]) ** 2).mean()
        reg = model.regularization(cfg, gen)
        if reg is not None:
            loss = loss + reg
        opt.zero_grad()
        loss.backward()
        model.densify_sparse_gradients()
        opt.step()
        if i >= warmup and i % block >= 2:  # the first steps of a block pay for the switch
            step_s[backend].append(time.perf_counter() - t0)
    samples_per_ray = float(out["samples_evaluated"]) / cfg.rays_per_batch

    # the encoding alone, on the samples one batch keeps (packed marching through the occupancy grid)
    idx = torch.randint(0, origins.shape[0], (cfg.rays_per_batch,), generator=gen)
    points = []
    orig_forward = enc.forward

    def capture(x, **kwargs):
        points.append(x.detach().reshape(-1, 3).clone())
        return orig_forward(x, **kwargs)

    enc.forward = capture
    with torch.no_grad():
        model.render(origins[idx], dirs[idx], near[idx], far[idx], white, generator=gen, training=True)
    enc.forward = orig_forward
    x = points[0]
    grad = torch.randn(x.shape[0], enc.out_dim, generator=gen)
    def fwd():
        with torch.no_grad():
            enc(x)

    def fwd_bwd():
        for t in enc.tables:
            t.grad = None
        (enc(x) * grad).sum().backward()

    timed = {(b, name): [] for b in BACKENDS for name in ("fwd", "fwd_bwd")}
    for _ in range(15):  # interleaved, so both backends see the same machine load
        for backend in BACKENDS:
            enc.backend = backend
            for name, fn in (("fwd", fwd), ("fwd_bwd", fwd_bwd)):
                t0 = time.perf_counter()
                fn()
                timed[backend, name].append(time.perf_counter() - t0)
    rows = {b: {"fwd_ms": 1000 * statistics.median(timed[b, "fwd"]),
                "fwd_bwd_ms": 1000 * statistics.median(timed[b, "fwd_bwd"]),
                "step_ms": 1000 * statistics.median(step_s[b]), "steps": len(step_s[b])} for b in BACKENDS}
    enc.backend = "auto"
    return {"threads": threads, "samples": x.shape[0], "samples_per_ray": samples_per_ray, "rows": rows,
            "encoding": type(enc).__name__}


def write_table(results: list[dict], path: Path, command: str) -> None:
    lines = [
        f"# Grid encoding on the CPU ({results[0]['encoding']}): numba kernels vs the PyTorch path",
        "",
        f"Command: `{command}` ({time.strftime('%Y-%m-%d')}). Lego 200 px, `grid` preset; both backends in one",
        "process, blocks of 20 training steps alternating between them; medians. The encoding rows time",
        "the samples of one training batch (2048 rays, after 300 training steps, in ray order), 15 repeats",
        "interleaved between the backends.",
        "",
        "| threads | samples | backend | encoding fwd ms | encoding fwd+bwd ms | training step ms | steps/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        for backend, row in r["rows"].items():
            name = "numba kernels" if backend == "auto" else "PyTorch ops"
            lines.append(f"| {r['threads']} | {r['samples']} | {name} | {row['fwd_ms']:.1f} | {row['fwd_bwd_ms']:.1f} | "
                         f"{row['step_ms']:.1f} | {1000 / row['step_ms']:.2f} |")
    lines.append("")
    for r in results:
        a, t = r["rows"]["auto"], r["rows"]["torch"]
        lines.append(f"- {r['threads']} thread(s): the kernels make the encoding's forward + backward "
                     f"{t['fwd_bwd_ms'] / a['fwd_bwd_ms']:.2f}x and a training step {t['step_ms'] / a['step_ms']:.2f}x "
                     f"faster ({r['samples_per_ray']:.1f} samples per ray).")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "grid_backend.md")
    ap.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="config overrides (grid.encoding=vm)")
    args = ap.parse_args()
    if not args.data.is_dir():
        raise SystemExit(f"{args.data}: no such scene (the lego 200 px set of ../shared/data)")
    if not grid_cpu.available():
        raise SystemExit("numba is not installed (or ANERF_GRID_BACKEND=torch): nothing to compare")
    results = []
    for threads in args.threads:
        r = measure(args.data, threads, args.steps, overrides=args.set)
        print(r, flush=True)
        results.append(r)
    command = "python bench/grid_backend.py " + " ".join(
        ["--threads", *map(str, args.threads), "--steps", str(args.steps), *(["--set", *args.set] if args.set else []),
         *(["--out", str(args.out.relative_to(ROOT))] if args.out.is_relative_to(ROOT) else [])])
    write_table(results, args.out, command)
    print(args.out.read_text())


if __name__ == "__main__":
    main()
