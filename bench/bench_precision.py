"""Precision and compilation as trades: fp32 vs bf16 autocast vs torch.compile, side by side.

    .venv/bin/python bench/bench_precision.py --out bench/results/precision.md

Measures, in one process and interleaved (so machine noise hits every variant alike), the
median time of

* one **adversarial training iteration** of the ``chairs-tiny-mlp`` generator (the GRAF-like
  MLP; the tri-planes of ``chairs-tiny`` are not measured here yet): fake render for the D step,
  D step with R1, G step through D;
* one **supervised fitting step** of the ``fast`` field (1024 rays x 48 stratified samples,
  forward + backward + Adam), of the ``vanilla`` 8 x 256 field, and of the ``grid`` preset's
  feature-grid field on one batch of packed samples (bf16 there = its decoder precision);

with bf16 autocast of the field (compositing, losses and the optimiser stay fp32) and with
``torch.compile`` of the field. It also reports the largest deviation of the bf16 / compiled
rendering from fp32 on the same inputs (the accuracy side of the trade at the level of one
image; the PSNR after a full fit is in ``fit_tradeoff.md``, row ``bf16``).
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _cpu_flags() -> str:
    try:
        flags = Path("/proc/cpuinfo").read_text().split("flags")[1].split("\n")[0]
        return ", ".join(f for f in ("avx512_bf16", "amx_bf16", "amx_tile", "avx512f", "avx2") if f" {f}" in flags)
    except Exception:  # noqa: BLE001
        return "unknown"


def _gan_setup(preset: str):
    from anerf.config import gan_preset
    from anerf.geometry import Intrinsics, make_pose_sampler
    from anerf.models.gan.discriminator import PatchDiscriminator
    from anerf.models.fields.mlp_field import RadianceField
    from anerf.models.gan.generator import RadianceGenerator
    from anerf.models.rendering.volume_renderer import RenderSettings

    c = gan_preset(preset)
    f = c.field
    torch.manual_seed(0)
    field = RadianceField(pos_bands=f.pos_bands, dir_bands=max(1, f.dir_bands), width=f.width, depth=f.depth,
                          skips=f.skips, color_width=f.color_width, shape_dim=c.shape_dim,
                          appearance_dim=c.appearance_dim, view_dependent=f.view_dependent is True)
    G = RadianceGenerator(field, Intrinsics.from_fov(math.radians(49.7), c.resolution, c.resolution),
                          make_pose_sampler("hemisphere", radius=2.5), torch.tensor([[-1.0] * 3, [1.0] * 3]),
                          RenderSettings(num_samples=c.num_samples), background=torch.ones(3))
    D = PatchDiscriminator(c.patch_size, base_channels=c.disc_channels, max_channels=c.disc_max_channels,
                           norm=c.disc_norm)
    return c, G, D


def _variants(G_field):
    compiled = torch.compile(G_field, dynamic=False)
    return {
        "fp32": (G_field, None),
        "bf16": (G_field, torch.bfloat16),
        "compile": (compiled, None),
    }


def gan_iteration(preset: str, reps: int) -> dict:
    from anerf.geometry import sample_patch_grid
    from anerf.models.gan.losses import d_loss_nonsaturating, g_loss_nonsaturating, r1_penalty

    c, G, D = _gan_setup(preset)
    opt_g = torch.optim.Adam(G.parameters(), lr=1e-4)
    opt_d = torch.optim.Adam(D.parameters(), lr=1e-4)
    gen = torch.Generator().manual_seed(0)
    b, k = c.batch_size, c.patch_size
    zs, za = G.sample_latents(b, gen)
    poses = G.sample_poses(b, gen)
    grid = sample_patch_grid(b, k, 0.5, 1.0, generator=gen)
    real = torch.rand(b, 3, k, k, generator=gen) * 2 - 1
    base_field = G.field
    variants = _variants(base_field)

    def step(name):
        G.field, dtype = variants[name]
        ctx = torch.autocast("cpu", dtype=dtype) if dtype else torch.autocast("cpu", enabled=False)
        with torch.no_grad(), ctx:
            fake = G(zs, za, poses, grid).float()
        r = real.clone().requires_grad_(True)
        d_real = D(r)
        loss_d = d_loss_nonsaturating(d_real, D(fake)) + r1_penalty(d_real, r)
        opt_d.zero_grad()
        loss_d.backward()
        opt_d.step()
        with ctx:
            fake = G(zs, za, poses, grid).float()
        loss_g = g_loss_nonsaturating(D(fake))
        opt_g.zero_grad()
        loss_g.backward()
        opt_g.step()

    times = _interleaved(step, list(variants), reps)
    with torch.no_grad():
        out = {}
        for name in variants:
            G.field, dtype = variants[name]
            ctx = torch.autocast("cpu", dtype=dtype) if dtype else torch.autocast("cpu", enabled=False)
            with ctx:
                out[name] = G.render(zs, za, poses, None, training=False)["rgb"].float()
    G.field = base_field
    dev = {n: float((out[n] - out["fp32"]).abs().max()) for n in variants}
    return {"what": f"GAN iteration, {preset} (batch {b}, {k}x{k} patches, {c.num_samples} samples)",
            "times": times, "max_abs_rgb_diff": dev}


def fit_step(kind: str, reps: int) -> dict:
    from anerf.models.fields.mlp_field import RadianceField
    from anerf.models.rendering.volume_renderer import RenderSettings, render_rays

    torch.manual_seed(0)
    if kind == "fast":
        field = RadianceField(pos_bands=7, dir_bands=2, width=64, depth=3, skips=(), color_width=32,
                              view_dependent=False, density_activation="trunc_exp")
        rays, samples = 1024, 48
    else:
        field = RadianceField()
        rays, samples = 1024, 64
    opt = torch.optim.Adam(field.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    o = torch.tensor([0.0, 0.0, 3.0]).expand(rays, 3)
    d = torch.nn.functional.normalize(torch.randn(rays, 3, generator=gen) * 0.2 + torch.tensor([0, 0, -1.0]), dim=-1)
    near, far = torch.full((rays,), 2.0), torch.full((rays,), 4.0)
    target = torch.rand(rays, 3, generator=gen)
    settings = RenderSettings(num_samples=samples, perturb=False)
    variants = _variants(field)

    def step(name):
        f, dtype = variants[name]
        ctx = torch.autocast("cpu", dtype=dtype) if dtype else torch.autocast("cpu", enabled=False)
        with ctx:
            out = render_rays(f, o, d, near, far, settings, background=torch.ones(3))
        loss = ((out["rgb"] - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    times = _interleaved(step, list(variants), reps)
    with torch.no_grad():
        res = {}
        for name, (f, dtype) in variants.items():
            ctx = torch.autocast("cpu", dtype=dtype) if dtype else torch.autocast("cpu", enabled=False)
            with ctx:
                res[name] = render_rays(f, o, d, near, far, settings, background=torch.ones(3))["rgb"].float()
    dev = {n: float((res[n] - res["fp32"]).abs().max()) for n in variants}
    return {"what": f"fit step, {kind} field ({rays} rays x {samples} samples)", "times": times,
            "max_abs_rgb_diff": dev}


def grid_step(resolution: int, reps: int) -> dict:
    """One grid training step at the field level: ``GridField`` (``GridConfig``'s 8 levels x 2
    features, finest ``resolution`` cells, 64-wide decoder; the grid preset's is 32) on the packed samples of one batch
    (2048 rays x ~8 samples = 16384 points), forward + backward + fused Adam. ``bf16`` is the
    field's own ``decoder_precision`` (grid lookups and interpolation stay fp32)."""
    from anerf.config import GridConfig
    from anerf.models.fields.grid_field import GridField

    g = GridConfig()
    torch.manual_seed(0)
    field = GridField([-1.0] * 3, [1.0] * 3, num_levels=g.num_levels, features_per_level=g.features_per_level,
                      log2_table_size=g.log2_table_size, base_resolution=g.base_resolution,
                      finest_resolution=resolution, hidden_width=g.hidden_width, geo_feat_dim=g.geo_feat_dim,
                      color_width=g.color_width, dir_bands=2, view_dependent=False, density_activation="trunc_exp")
    opt = torch.optim.Adam(field.parameters(), lr=1e-2, eps=1e-15, fused=True)
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(16384, 3, generator=gen) * 2 - 1
    target = torch.rand(16384, 3, generator=gen)
    variants = {"fp32": (field, "fp32"), "bf16": (field, "bf16"), "compile": (torch.compile(field, dynamic=False), "fp32")}

    def run(name):
        f, precision = variants[name]
        field.decoder_precision = precision
        sigma, rgb = f(x)
        return sigma, rgb

    def step(name):
        sigma, rgb = run(name)
        loss = ((rgb - target) ** 2).mean() + 1e-3 * sigma.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    times = _interleaved(step, list(variants), reps)
    with torch.no_grad():
        res = {n: run(n)[1].float() for n in variants}
    field.decoder_precision = "fp32"
    dev = {n: float((res[n] - res["fp32"]).abs().max()) for n in variants}
    return {"what": f"fit step, grid field ({resolution}^3 finest, 16384 packed samples)", "times": times,
            "max_abs_rgb_diff": dev}


def _interleaved(step, names: list[str], reps: int) -> dict[str, list[float]]:
    for n in names:  # warm-up (and compilation)
        t = time.perf_counter()
        step(n)
        step(n)
        if n == "compile":
            print(f"  compile warm-up {time.perf_counter() - t:.1f} s", flush=True)
    times: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(reps):
        for n in names:
            t = time.perf_counter()
            step(n)
            times[n].append(time.perf_counter() - t)
    return times


def end_to_end(seconds: float) -> list[str]:
    """The whole-run side of the trade: the ``fast`` preset fitted for ``seconds`` in fp32, bf16 and
    compiled, each in its own process (``bench/fit_tradeoff.py --one``, its 64 px chair); markdown lines."""
    import json
    import subprocess
    import tempfile

    sys.path.insert(0, str(ROOT / "bench"))
    from fit_tradeoff import make_dataset

    tmp = Path(tempfile.mkdtemp(prefix="anerf_precision_"))
    data = make_dataset(tmp)
    points = [seconds / 3, 2 * seconds / 3, seconds]
    rows = []
    for name in ("fast", "bf16", "compile"):
        print(f"[precision] end to end: {name} ({seconds:g} s)", flush=True)
        cmd = [sys.executable, str(ROOT / "bench" / "fit_tradeoff.py"), "--one", name, "--data", str(data), "--out",
               str(tmp / name), "--seconds", str(seconds), "--points", ",".join(f"{p:g}" for p in points)]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"end-to-end {name} failed:\n{res.stderr[-3000:]}")
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    base = rows[0]
    out = [f"## Whole fits: the fast preset for {seconds:g} s of training (64 px chair, 20 test views)", "",
           "Same data and evaluation as `bench/fit_tradeoff.py` (which has these rows too); each variant in its own "
           "process, one after the other; compile time counts as training time.", "",
           "| variant | iterations | rays/s | rays/s vs fp32 | samples/ray (train) | peak RSS MB | "
           + " | ".join(f"PSNR @{p:g}s" for p in points) + " | SSIM |",
           "|---|---:|---:|---:|---:|---:|" + "---:|" * len(points) + "---:|"]
    for r in rows:
        label = {"fast": "fp32", "bf16": "bf16 autocast", "compile": "torch.compile"}[r["name"]]
        out.append(f"| {label} | {r['steps']} | {r['rays_per_s']:.0f} | {r['rays_per_s'] / base['rays_per_s']:.2f}x | "
                   f"{r['samples_per_ray']:.1f} | {r['peak_rss_mb']:.0f} | "
                   + " | ".join(f"{e['test_psnr']:.2f}" for e in r["evals"]) + f" | {r['evals'][-1]['test_ssim']:.4f} |")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "precision.md")
    p.add_argument("--reps", type=int, default=15)
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    p.add_argument("--end-to-end", type=float, default=60.0, metavar="SECONDS",
                   help="also fit the fast preset for this long in fp32 / bf16 / compile, one process each, "
                        "with bench/fit_tradeoff.py's data and overrides (0: skip)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    results = []
    for fn, arg, reps in ((gan_iteration, "chairs-tiny-mlp", args.reps), (fit_step, "fast", args.reps),
                          (fit_step, "vanilla", max(3, args.reps // 3)), (grid_step, 128, args.reps)):
        print(f"[precision] {fn.__name__} {arg}", flush=True)
        results.append(fn(arg, reps))
    lines = ["# Precision and compilation trades (fp32 / bf16 autocast / torch.compile)", "",
             f"- date: {datetime.date.today()}; machine: {platform.machine()}, {os.cpu_count()} cores, "
             f"torch threads {args.threads}, CPU flags: {_cpu_flags()}; torch {torch.__version__}",
             f"- command: `.venv/bin/python bench/bench_precision.py --reps {args.reps} --end-to-end {args.end_to_end:g}` "
             f"(per-step part: wall {time.perf_counter() - t0:.0f} s); per-step variants interleaved, medians",
             "", "| workload | fp32 (ms) | bf16 (ms) | compile (ms) | bf16 speed-up | compile speed-up | "
             "max abs RGB diff bf16 | max abs RGB diff compile |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        med = {n: statistics.median(v) * 1000 for n, v in r["times"].items()}
        lines.append(f"| {r['what']} | {med['fp32']:.1f} | {med['bf16']:.1f} | {med['compile']:.1f} | "
                     f"{med['fp32'] / med['bf16']:.2f}x | {med['fp32'] / med['compile']:.2f}x | "
                     f"{r['max_abs_rgb_diff']['bf16']:.2e} | {r['max_abs_rgb_diff']['compile']:.2e} |")
    if args.end_to_end > 0:
        lines += ["", *end_to_end(args.end_to_end)]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
