"""Training the ``"chairs"`` feature space: procedural chairs rendered, a network fitted to their parameters.

The network, what it predicts and the weights file are those of :mod:`anerf.eval.chair_features`;
this module makes the file (``anerf make-chair-features --out PATH``): it renders the chairs (in a
process pool), trains a :class:`~anerf.eval.chair_features.ChairNet`, measures it on held-out
chairs and writes the weights.

The data
--------
Render a procedural chair (seeds from :data:`DEFAULT_FIRST_SEED` = 100000 on, disjoint from the
seeds 0 .. N-1 that ``anerf prepare --procedural N`` uses) from a random viewpoint, over white,
with the project's renderer; the network learns to predict its generator parameters from the
image (the targets of :func:`~anerf.eval.chair_features.chair_targets`, masked where the chair's
style does not use them).

Viewpoints: 75 % of the views from the 3D Chairs prior (``make_pose_sampler("chairs3d",
mode="continuous", radius=2.5)``: azimuth uniform, elevation 20 .. 30 deg), 25 % from a wider
prior (elevation 5 .. 50 deg, radius 2.3 .. 3.0) so the features do not hinge on one pose prior;
the field of view is the one ``anerf prepare`` derives for radius 2.5 (:func:`anerf.data.prepare
.auto_fov`), the mesh is sphere-normalised as in ``anerf prepare``; 80 % of the chairs under the
renderer's fixed lights, 20 % under a random light setup. Augmentations: horizontal flips
(chairs are left-right symmetric), small shifts (up to ~6 % of the image) and scales (+-6 %),
and for half the images the picture downsampled to 32 px (area filter, as
:func:`anerf.data.collections.load_collection` does) and back up, so the space works at the
GAN's 32 px resolution.

Training
--------
Adam (cosine decay, batch 128) at ~1000 images / s on this 2-core CPU (bf16 autocast where the CPU
has AMX-bf16, one torch thread); the defaults (4000 chairs x 3 views, a tenth of the chairs held
out, 14 epochs) take about 3-4 minutes with rendering. The held-out metrics
(:func:`evaluate_chair_net`, at the render size and through 32 px) go into the weights file's
metadata, written by :func:`save_chair_features`.
"""

from __future__ import annotations

import io
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import torch
import torch.nn.functional as F

from anerf.eval.chair_features import (
    CATEGORICAL_TARGETS,
    CHAIR_FEATURES_FORMAT,
    CHAIR_FEATURES_VERSION,
    CONTINUOUS_TARGETS,
    DEFAULT_CHANNELS,
    ChairNet,
    chair_targets,
    split_chair_net_outputs,
)

__all__ = [
    "DEFAULT_FIRST_SEED",
    "evaluate_chair_net",
    "fit_chair_net",
    "render_chair_views",
    "save_chair_features",
    "train_chair_features",
]

#: First procedural chair seed used for training (``anerf prepare --procedural N`` uses 0 .. N-1).
DEFAULT_FIRST_SEED = 100_000

# viewpoints: the 3D Chairs prior (continuous) most of the time, a wider prior otherwise
MAIN_SAMPLER = {"mode": "continuous", "radius": 2.5}
WIDE_SAMPLER = {"mode": "continuous", "radius": [2.3, 3.0],
                "elevations": [math.radians(5.0), math.radians(50.0)]}
WIDE_FRACTION = 0.25
RANDOM_LIGHT_FRACTION = 0.2
LOW_RES = 32  # the GAN's resolution: half the training images pass through it


# ---------------------------------------------------------------------------------------------
# the targets' statistics and the weights file
# ---------------------------------------------------------------------------------------------
def _target_meta(values: torch.Tensor, relevant: torch.Tensor) -> tuple[list[dict], list[dict]]:
    """Normalisation stats of the continuous targets (over the relevant entries) and the heads."""
    cont = []
    for j, (name, group, _, _) in enumerate(CONTINUOUS_TARGETS):
        v = values[relevant[:, j], j].double()
        mean = float(v.mean()) if v.numel() else 0.0
        std = float(v.std(correction=0)) if v.numel() > 1 else 1.0
        cont.append({"name": name, "group": group, "mean": mean, "std": std if std > 1e-8 else 1.0})
    cats = [{"name": name, "group": group, "classes": list(opts)} for name, group, opts, _, _ in CATEGORICAL_TARGETS]
    return cont, cats


def save_chair_features(path: str | Path, net: ChairNet, meta: dict[str, Any]) -> Path:
    """Write ``net``'s state dict and ``meta`` atomically to ``path`` (the format: :mod:`anerf.eval.chair_features`)."""
    from anerf import __version__
    from anerf.io import atomic_write_bytes

    meta = {**meta, "channels": list(net.channels), "feature_dim": net.feature_dim}
    obj = {"format": CHAIR_FEATURES_FORMAT, "version": CHAIR_FEATURES_VERSION, "anerf_version": __version__,
           "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}, "meta": meta}
    buf = io.BytesIO()
    torch.save(obj, buf)
    return atomic_write_bytes(path, buf.getvalue())


# ---------------------------------------------------------------------------------------------
# training data: procedural chairs rendered with the project's renderer
# ---------------------------------------------------------------------------------------------
_WORKER_RENDERER: dict[int, Any] = {}


def _chair_generator(chair_seed: int, seed: int) -> torch.Generator:
    return torch.Generator().manual_seed((int(seed) * 1_000_003 + int(chair_seed)) % (2**63))


def _render_chairs(seeds: Sequence[int], views: int, res: int, seed: int) -> list[tuple[int, Any, Any, float]]:
    """``[(chair seed, uint8 (views, res, res, 3) over white, ChairParams, normalisation scale)]`` (one process)."""
    from anerf.data.meshes import build_chair_mesh, normalise_mesh, sample_chair_params
    from anerf.data.prepare import auto_fov
    from anerf.data.render import LightSetup, MeshRenderer
    from anerf.geometry import Cameras, Intrinsics, make_pose_sampler

    if res not in _WORKER_RENDERER:
        _WORKER_RENDERER[res] = MeshRenderer(res, res, background="white", depth_mode="raster", uint8=True)
    renderer = _WORKER_RENDERER[res]
    main = make_pose_sampler("chairs3d", **MAIN_SAMPLER)
    wide = make_pose_sampler("chairs3d", **WIDE_SAMPLER)
    intr = Intrinsics.from_fov(math.radians(auto_fov({"radius": MAIN_SAMPLER["radius"]})), res, res)
    out = []
    for s in seeds:
        params = sample_chair_params(int(s))
        mesh, norm = normalise_mesh(build_chair_mesh(params, normalise=False), mode="sphere")  # as anerf prepare
        gen = _chair_generator(s, seed)
        c2w = torch.where((torch.rand(views, generator=gen) < WIDE_FRACTION)[:, None, None],
                          wide.sample(views, generator=gen), main.sample(views, generator=gen))
        renderer.set_mesh(mesh)
        random_light = bool(torch.rand(1, generator=gen)[0] < RANDOM_LIGHT_FRACTION)
        renderer.set_lights(LightSetup.random(gen) if random_light else LightSetup.default())
        rgb = renderer.render(Cameras(intr, c2w.float())).rgba[..., :3].numpy().copy()
        out.append((int(s), rgb, params, float(norm.scale)))
    return out


def render_chair_views(seeds: Sequence[int], views: int, res: int, *, seed: int = 0, workers: int = 1,
                       show_progress: bool = True) -> tuple[torch.Tensor, list[Any], list[float]]:
    """Render ``views`` views of each procedural chair of ``seeds`` over white.

    Returns:
        ``images (len(seeds), views, 3, res, res)`` uint8, the chairs' ``ChairParams`` and their
        mesh normalisation scales (for :func:`~anerf.eval.chair_features.chair_targets`), in the order of ``seeds``. Viewpoints and lights are drawn per chair from ``seed`` and the chair
        seed (see the module docstring), so the set is the same for any ``workers``.
    """
    from anerf.progress import progress_bar

    from anerf.data.render import ensure_gl_platform

    seeds = [int(s) for s in seeds]
    if views < 1 or res < 8:
        raise ValueError(f"need views >= 1 and res >= 8, got views={views}, res={res}")
    ensure_gl_platform()  # chosen once; spawned workers inherit PYOPENGL_PLATFORM
    results: dict[int, tuple[Any, Any, float]] = {}
    chunk = 8
    parts = [seeds[i:i + chunk] for i in range(0, len(seeds), chunk)]
    with progress_bar(total=len(seeds), desc="render chairs", unit="chair", disable=not show_progress) as bar:
        if workers <= 1 or len(parts) <= 1:
            for part in parts:
                for s, rgb, params, scale in _render_chairs(part, views, res, seed):
                    results[s] = (rgb, params, scale)
                bar.update(len(part))
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            # spawn: a forked child must not inherit the parent's GL state
            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
                futures = {pool.submit(_render_chairs, part, views, res, seed): len(part) for part in parts}
                for fut in as_completed(futures):
                    for s, rgb, params, scale in fut.result():
                        results[s] = (rgb, params, scale)
                    bar.update(futures[fut])
    images = torch.stack([torch.from_numpy(results[s][0]) for s in seeds]).permute(0, 1, 4, 2, 3).contiguous()
    return images, [results[s][1] for s in seeds], [results[s][2] for s in seeds]


# ---------------------------------------------------------------------------------------------
# training and held-out metrics
# ---------------------------------------------------------------------------------------------
def _augment(x: torch.Tensor, generator: torch.Generator, low_res: int | None) -> torch.Tensor:
    """Flips, small shifts / scales (white fill) and, for half the batch, a trip through ``low_res`` px.

    ``x``: ``(B, 3, S, S)`` in ``[0, 1]``.
    """
    b, _, s, _ = x.shape
    flip = torch.rand(b, generator=generator) < 0.5
    x = torch.where(flip[:, None, None, None], x.flip(-1), x)
    scale = 1.0 + 0.06 * (2.0 * torch.rand(b, generator=generator) - 1.0)
    shift = 0.12 * (2.0 * torch.rand(b, 2, generator=generator) - 1.0)  # of the half-width: +-6 % of the image
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0] = theta[:, 1, 1] = 1.0 / scale
    theta[:, :, 2] = shift
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    # grid_sample fills with 0: warp the complement so the fill is white
    x = 1.0 - F.grid_sample(1.0 - x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    if low_res is not None and low_res < s:
        small = torch.rand(b, generator=generator) < 0.5
        if small.any():
            lo = F.interpolate(x[small], size=(low_res, low_res), mode="area")
            x = x.clone()
            x[small] = F.interpolate(lo, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
    return x


def _loss(out: torch.Tensor, y: torch.Tensor, m: torch.Tensor, cls: torch.Tensor, meta: dict[str, Any]
          ) -> torch.Tensor:
    """Mean over targets of the masked MSE (standardised regression) + mean cross-entropy of the heads."""
    reg, logits = split_chair_net_outputs(out, meta)
    mf = m.float()
    mse = (((reg - y) ** 2) * mf).sum(0) / mf.sum(0).clamp_min(1.0)
    present = mf.sum(0) > 0
    loss_reg = mse[present].mean() if present.any() else out.sum() * 0.0
    ces = [F.cross_entropy(lg, cls[:, k], ignore_index=-1, reduction="sum") / (cls[:, k] >= 0).sum()
           for k, lg in enumerate(logits) if (cls[:, k] >= 0).any()]
    loss_cls = torch.stack(ces).mean() if ces else out.sum() * 0.0
    return loss_reg + loss_cls


@torch.no_grad()
def _predict(net: ChairNet, images: torch.Tensor, size: int, low_res: int | None = None,
             batch: int = 256) -> torch.Tensor:
    net.eval()
    outs = []
    for i in range(0, images.shape[0], batch):
        x = images[i:i + batch].float() / 255.0
        if x.shape[-1] != size:
            x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
        if low_res is not None and low_res < size:
            x = F.interpolate(F.interpolate(x, size=(low_res, low_res), mode="area"), size=(size, size),
                              mode="bilinear", align_corners=False, antialias=True)
        outs.append(net(2.0 * x - 1.0))
    return torch.cat(outs)


def evaluate_chair_net(net: ChairNet, images: torch.Tensor, params: Sequence[Any], meta: dict[str, Any], *,
                       scales: Sequence[float] | None = None, low_res: int | None = None) -> dict[str, Any]:
    """Held-out metrics of ``net`` on ``images (N, 3, H, W)`` uint8 of chairs ``params`` (one per
    image, with their normalisation ``scales``, see :func:`~anerf.eval.chair_features.chair_targets`), optionally passed
    through ``low_res`` px first.

    Returns ``{"r2": {name: R^2}, "accuracy": {name: acc}, "chance": {name: majority-class acc},
    "groups": {"shape_r2", "colour_r2", "style_accuracy", "style_chance"},
    "loss", "images"}``. R^2 = 1 - SSE / SST over the images where the parameter applies
    (``None`` with fewer than 2 such images or no variance); group values are means.
    """
    out = _predict(net, images, int(meta["input_size"]), low_res)
    values, relevant, classes = chair_targets(params, scales)
    mean = torch.tensor([c["mean"] for c in meta["continuous"]])
    std = torch.tensor([c["std"] for c in meta["continuous"]])
    y = (values - mean) / std
    loss = float(_loss(out, y, relevant, classes, meta))
    reg, logits = split_chair_net_outputs(out, meta)
    pred = reg * std + mean
    r2: dict[str, float | None] = {}
    for j, c in enumerate(meta["continuous"]):
        sel = relevant[:, j]
        v, p = values[sel, j].double(), pred[sel, j].double()
        sst = float(((v - v.mean()) ** 2).sum()) if v.numel() > 1 else 0.0
        r2[c["name"]] = None if sst <= 1e-12 else 1.0 - float(((v - p) ** 2).sum()) / sst
    acc, chance = {}, {}
    for k, c in enumerate(meta["categorical"]):
        sel = classes[:, k] >= 0
        if not sel.any():
            acc[c["name"]] = chance[c["name"]] = None
            continue
        t = classes[sel, k]
        acc[c["name"]] = float((logits[k][sel].argmax(1) == t).float().mean())
        chance[c["name"]] = float(torch.bincount(t, minlength=len(c["classes"])).max()) / t.numel()

    def _mean(d: dict, group: str, entries: list[dict]) -> float | None:
        vals = [d[e["name"]] for e in entries if e["group"] == group and d.get(e["name"]) is not None]
        return sum(vals) / len(vals) if vals else None

    groups = {"shape_r2": _mean(r2, "shape", meta["continuous"]),
              "colour_r2": _mean(r2, "colour", meta["continuous"]),
              "style_accuracy": _mean(acc, "style", meta["categorical"]),
              "style_chance": _mean(chance, "style", meta["categorical"])}
    return {"images": int(images.shape[0]), "loss": loss, "groups": groups, "r2": r2, "accuracy": acc,
            "chance": chance}


@dataclass
class FitResult:
    """What :func:`fit_chair_net` returns: the trained network, its metadata and the loss history."""

    net: ChairNet
    meta: dict[str, Any]
    epoch_losses: list[float]
    initial_loss: float  # on the (unaugmented) training images, before training
    final_loss: float  # the same after training
    seconds: float


def fit_chair_net(images: torch.Tensor, params: Sequence[Any], *, scales: Sequence[float] | None = None,
                  epochs: int = 14, batch_size: int = 128,
                  lr: float = 2e-3, seed: int = 0, input_size: int = 64,
                  channels: Sequence[int] = DEFAULT_CHANNELS, feature_dim: int = 128,
                  low_res: int | None = LOW_RES, precision: str = "auto", threads: int | None = 1,
                  show_progress: bool = True) -> FitResult:
    """Train a :class:`~anerf.eval.chair_features.ChairNet` on ``images (N, 3, H, W)`` uint8 with one ``ChairParams`` (and
    normalisation scale, see :func:`~anerf.eval.chair_features.chair_targets`) per image.

    Adam with a cosine learning-rate decay (and a short warm-up), batch size ``batch_size``,
    augmentations of :func:`_augment`; targets standardised with the training set's statistics
    (stored in the returned ``meta``). Deterministic for a given ``seed`` on one machine.

    ``precision``: ``"bf16"`` (autocast of the convolutions, weights and optimiser fp32),
    ``"fp32"``, or ``"auto"``: bf16 where the CPU has AMX-bf16 (1.8x faster here), else fp32.
    ``threads``: torch threads while training (restored after); 1 by default, measured 2-4x faster
    than 2 threads on a 2-core machine another job also uses; ``None`` keeps torch's setting.
    """
    if images.dtype != torch.uint8 or images.dim() != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be uint8 (N, 3, H, W), got {images.dtype} {tuple(images.shape)}")
    if len(params) != images.shape[0] or images.shape[0] < 2:
        raise ValueError(f"need one ChairParams per image and at least 2 images, got {len(params)} for "
                         f"{images.shape[0]}")
    if epochs < 1 or batch_size < 2:
        raise ValueError(f"epochs >= 1 and batch_size >= 2 required, got {epochs}, {batch_size}")
    if precision not in ("auto", "bf16", "fp32"):
        raise ValueError(f"precision must be 'auto', 'bf16' or 'fp32', got {precision!r}")
    if precision == "auto":
        precision = "bf16" if _fast_bf16() else "fp32"
    old_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        return _fit(images, params, scales, epochs, batch_size, lr, seed, input_size, channels, feature_dim, low_res,
                    precision, show_progress)
    finally:
        torch.set_num_threads(old_threads)


def _fast_bf16() -> bool:
    """CPU with AMX-bf16 (where bf16 convolutions are about twice as fast as fp32)."""
    try:
        return bool(torch.cpu._is_amx_tile_supported())
    except Exception:  # noqa: BLE001 - private API: absent means unknown, use fp32
        return False


def _fit(images, params, scales, epochs, batch_size, lr, seed, input_size, channels, feature_dim, low_res, precision,
         show_progress) -> FitResult:
    from anerf.progress import progress_bar

    t0 = time.perf_counter()
    if images.shape[-1] != input_size or images.shape[-2] != input_size:
        images = torch.cat([
            (F.interpolate(images[i:i + 512].float() / 255.0, size=(input_size, input_size), mode="bilinear",
                           align_corners=False, antialias=True) * 255.0 + 0.5).clamp(0, 255).to(torch.uint8)
            for i in range(0, images.shape[0], 512)])
    values, relevant, classes = chair_targets(params, scales)
    cont, cats = _target_meta(values, relevant)
    meta = {"input_size": int(input_size), "input_range": [-1.0, 1.0], "continuous": cont, "categorical": cats,
            "length_units": "normalised: the chair's bounding sphere has radius 1 (metres x normalisation scale)",
            "precision": precision}
    mean = torch.tensor([c["mean"] for c in cont])
    std = torch.tensor([c["std"] for c in cont])
    y = (values - mean) / std

    torch.manual_seed(seed)  # the network's initialisation
    gen = torch.Generator().manual_seed(seed)
    net = ChairNet(channels, feature_dim).to(memory_format=torch.channels_last)
    n = images.shape[0]
    batch_size = min(batch_size, n)
    steps_per_epoch = n // batch_size  # drop the last partial batch (batch norm, stable step sizes)
    total = epochs * steps_per_epoch
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    warm = max(1, min(100, total // 20))
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: min(1.0, (i + 1) / warm) * 0.5 * (1.0 + math.cos(math.pi * min(i, total) / total)))

    def _eval_loss() -> float:
        out = _predict(net, images, input_size)
        return float(_loss(out, y, relevant, classes, meta))

    initial = _eval_loss()
    losses = []
    bar = progress_bar(total=total, desc="train chair net", unit="step", disable=not show_progress)
    for _ in range(epochs):
        net.train()
        order = torch.randperm(n, generator=gen)
        running, count = 0.0, 0
        for i in range(steps_per_epoch):
            idx = order[i * batch_size:(i + 1) * batch_size]
            x = _augment(images[idx].float() / 255.0, gen, low_res)
            x = (2.0 * x - 1.0).contiguous(memory_format=torch.channels_last)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
                out = net(x)
            loss = _loss(out.float(), y[idx], relevant[idx], classes[idx], meta)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            running, count = running + float(loss.detach()), count + 1
            bar.update(1)
            bar.set_postfix(loss=f"{running / count:.3f}")
        losses.append(running / max(count, 1))
    bar.close()
    final = _eval_loss()
    net = net.to(memory_format=torch.contiguous_format).eval()
    return FitResult(net=net, meta=meta, epoch_losses=losses, initial_loss=initial, final_loss=final,
                     seconds=time.perf_counter() - t0)


def train_chair_features(out: str | Path, *, chairs: int = 4000, views: int = 3, res: int = 64, epochs: int = 14,
                         seed: int = 0, workers: int = 2, first_seed: int = DEFAULT_FIRST_SEED,
                         held_out: float = 0.1, batch_size: int = 128, lr: float = 2e-3, input_size: int = 64,
                         channels: Sequence[int] = DEFAULT_CHANNELS, feature_dim: int = 128,
                         precision: str = "auto", threads: int | None = 1,
                         show_progress: bool = True) -> dict[str, Any]:
    """Render ``chairs`` procedural chairs (seeds ``first_seed ..``) x ``views``, hold out a fraction
    ``held_out`` of the *chairs*, train the network and write the weights file ``out``.

    Returns a summary: ``path``, ``seconds`` (render / train / total), ``initial_loss`` /
    ``final_loss`` / ``epoch_losses`` (training set), ``held_out`` (metrics at ``res`` px) and
    ``held_out_32px`` (the same images through 32 px), as also stored in the file's metadata.
    """
    if chairs < 2:
        raise ValueError(f"need at least 2 chairs, got {chairs}")
    if not 0.0 <= held_out < 1.0:
        raise ValueError(f"held_out must be a fraction in [0, 1), got {held_out}")
    t0 = time.perf_counter()
    seeds = list(range(int(first_seed), int(first_seed) + int(chairs)))
    images, params, scales = render_chair_views(seeds, views, res, seed=seed, workers=workers,
                                                show_progress=show_progress)
    t_render = time.perf_counter() - t0
    n_held = min(chairs - 1, int(round(held_out * chairs)))
    perm = torch.randperm(chairs, generator=torch.Generator().manual_seed(seed + 7919)).tolist()
    held, train = sorted(perm[:n_held]), sorted(perm[n_held:])

    def _flat(idx: list[int]) -> tuple[torch.Tensor, list[Any], list[float]]:
        return (images[idx].flatten(0, 1), [params[i] for i in idx for _ in range(views)],
                [scales[i] for i in idx for _ in range(views)])

    train_images, train_params, train_scales = _flat(train)
    fit = fit_chair_net(train_images, train_params, scales=train_scales, epochs=epochs, batch_size=batch_size, lr=lr, seed=seed,
                        input_size=input_size, channels=channels, feature_dim=feature_dim,
                        precision=precision, threads=threads, show_progress=show_progress)
    metrics, metrics_low = None, None
    if held:
        held_images, held_params, held_scales = _flat(held)
        metrics = evaluate_chair_net(fit.net, held_images, held_params, fit.meta, scales=held_scales)
        if res > LOW_RES:
            metrics_low = evaluate_chair_net(fit.net, held_images, held_params, fit.meta, scales=held_scales,
                                             low_res=LOW_RES)
    seconds = {"render": t_render, "train": fit.seconds}
    meta = {
        **fit.meta,
        "training": {
            "first_seed": int(first_seed), "chairs": int(chairs), "views": int(views), "res": int(res),
            "epochs": int(epochs), "seed": int(seed), "batch_size": int(batch_size), "lr": float(lr),
            "train_chairs": len(train), "held_out_seeds": [seeds[i] for i in held],
            "train_images": int(train_images.shape[0]),
            "background": "white", "normalise": "sphere", "fov": "auto_fov(radius 2.5), as anerf prepare",
            "sampler": {"name": "chairs3d", "main": MAIN_SAMPLER, "wide": WIDE_SAMPLER,
                        "wide_fraction": WIDE_FRACTION},
            "random_light_fraction": RANDOM_LIGHT_FRACTION, "low_res_augmentation": LOW_RES,
            "initial_loss": fit.initial_loss, "final_loss": fit.final_loss, "epoch_losses": fit.epoch_losses,
            "seconds": seconds,
        },
        "held_out": metrics,
        "held_out_32px": metrics_low,
    }
    path = save_chair_features(out, fit.net, meta)
    seconds["total"] = time.perf_counter() - t0
    return {"path": str(path), "seconds": seconds, "initial_loss": fit.initial_loss, "final_loss": fit.final_loss,
            "epoch_losses": fit.epoch_losses, "held_out": metrics, "held_out_32px": metrics_low,
            "train_images": int(train_images.shape[0]), "held_out_chairs": len(held),
            "parameters": sum(p.numel() for p in fit.net.parameters())}
