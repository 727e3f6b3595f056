"""Adversarial training of the 3D-aware generator: ``anerf train DATA --preset P --out RUN``.

The paper's Algorithm 1 (GRAF's training loop), one iteration:

1. **D step**: ``B`` real patches (random images, random patch scale / shift) and ``B`` fake
   patches rendered by ``G`` from ``z ~ N(0, I)`` and poses from the data's pose prior, without
   gradients into ``G``; ``L_D = softplus(-D(real)) + softplus(D(fake))`` plus the R1 penalty
   ``r1_weight * E ||grad D(real)||^2`` (every ``r1_every`` steps, weight times ``r1_every``).
2. **G step**: new latents and poses, ``L_G = softplus(-D(G(z, pose)))`` (non-saturating).
3. EMA of ``G``'s weights (``ema_decay``); samples and metrics use the EMA generator.

All randomness comes from one ``torch.Generator`` saved in every checkpoint, so a resumed run
continues with exactly the losses the uninterrupted run would have had. ``RUN`` holds
``config.json``, ``metrics.jsonl``, ``samples/step_XXXXXXX.png`` (fixed latents and poses),
``checkpoints/latest.pt`` (atomic; also written on SIGINT / SIGTERM) and ``checkpoints/best.pt``
(lowest KID).
"""

from __future__ import annotations

import contextlib
import math
import resource
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from anerf.config import GanConfig, gan_config_from_dict
from anerf.geometry import sample_image_patches, sample_patch_grid
from anerf.io import atomic_save_image
from anerf.progress import progress_bar
from anerf.train.run_folder import RunFolder, progress_total, stop_on_signals

__all__ = ["train", "derive_settings", "patch_scale_bounds", "density_noise_at", "pe_progress_at", "set_pe_progress"]


# ----------------------------------------------------------------------------- schedules
def patch_scale_bounds(config: GanConfig, step: int) -> tuple[float, float]:
    """``(s_min, s_max)`` of the patch scale at ``step``: GRAF's ``s_min = max_scale * exp(-k * anneal)``
    with ``k = 3 step / 1000`` (GRAF steps ``k`` every 1000 iterations; continuous here, the same curve),
    floored at ``min_scale``."""
    k = 3.0 * step / 1000.0
    s_min = max(config.min_scale, config.max_scale * math.exp(-k * config.scale_anneal))
    return min(s_min, config.max_scale), config.max_scale


def pe_progress_at(config: GanConfig, step: int, progress: float | None = None) -> float:
    """Coarse-to-fine progress of the positional encoding (1: every band); ``progress`` is the run's
    fraction of planned images (used when ``pe_warmup_fraction`` is set)."""
    if config.pe_warmup_fraction is not None:
        f = config.pe_warmup_fraction
        return 1.0 if f <= 0 else min(1.0, (progress or 0.0) / f)
    return 1.0 if config.pe_warmup_steps <= 0 else min(1.0, step / config.pe_warmup_steps)


def set_pe_progress(G: nn.Module, progress: float, run_progress: float | None = None) -> None:
    """Schedules inside the generator: the field's encoding window, and ``G.set_progress`` (e.g. the
    tri-planes' blob fade) with the run's fraction of planned images."""
    field = getattr(G, "field", None)
    if field is not None and hasattr(field, "set_progress"):
        field.set_progress(progress)
    if run_progress is not None and hasattr(G, "set_progress"):
        G.set_progress(run_progress)


def density_noise_at(config: GanConfig, step: int, progress: float | None = None) -> float:
    """Density noise std, decaying linearly to 0 over ``density_noise_steps`` (or ``density_noise_fraction``
    of the planned images)."""
    if config.density_noise <= 0:
        return 0.0
    if config.density_noise_fraction is not None:
        f = config.density_noise_fraction
        return 0.0 if f <= 0 else config.density_noise * max(0.0, 1.0 - (progress or 0.0) / f)
    if config.density_noise_steps <= 0:
        return 0.0
    return config.density_noise * max(0.0, 1.0 - step / config.density_noise_steps)


def blur_sigma_at(config: GanConfig, progress: float) -> float:
    """Blur of D's inputs (px): ``blur_sigma`` faded linearly to 0 over ``blur_fraction`` of the run (EG3D)."""
    if config.blur_sigma <= 0 or config.blur_fraction <= 0:
        return 0.0
    return config.blur_sigma * max(0.0, 1.0 - progress / config.blur_fraction)


def opacity_prior_at(config: GanConfig, progress: float) -> float:
    """Weight of the opacity prior, ramped in linearly over ``opacity_prior_fraction`` of the run."""
    if config.opacity_prior <= 0:
        return 0.0
    f = config.opacity_prior_fraction
    return config.opacity_prior * (1.0 if f <= 0 else min(1.0, progress / f))


def ema_decay_at(config: GanConfig, images_seen: int) -> float:
    """Per-step EMA decay. With ``ema_kimg`` (EG3D / StyleGAN2): a half-life of ``min(ema_kimg * 1000,
    ema_rampup * images_seen)`` images, so a short run averages over its recent past instead of
    keeping its random start, and a long run reaches the full half-life; else ``ema_decay``."""
    if config.ema_kimg is None:
        return config.ema_decay
    half_life = config.ema_kimg * 1000.0
    if config.ema_rampup is not None and config.ema_rampup > 0:
        half_life = min(half_life, images_seen * config.ema_rampup)
    return 0.5 ** (config.batch_size / max(half_life, 1e-8))


#: steps timed before a time-budgeted run fixes its planned length (images the budget will see)
PLAN_WARMUP_STEPS = 10


def planned_images(config: GanConfig, seconds_per_step: float | None = None) -> int | None:
    """Images the run will see: ``iters x batch`` when the iteration count bounds it, else the time
    budget times the measured rate (``None`` until measured). Schedules are fractions of this."""
    by_iters = config.iters * config.batch_size if config.iters is not None else None
    if config.minutes is None:
        return by_iters
    if seconds_per_step is None:
        return None
    by_time = int(config.minutes * 60.0 / max(seconds_per_step, 1e-9) * config.batch_size)
    return by_time if by_iters is None else min(by_iters, by_time)


# ----------------------------------------------------------------------------- models
def _view_dependent(config: GanConfig, collection) -> bool:
    flag = config.field.view_dependent
    if flag != "auto":
        return bool(flag)
    if collection.kind != "prepared":
        return True
    try:  # same surface point, same colour in every view -> Lambertian, no view dependence
        from anerf.eval.dataset_check import check_dataset

        report = check_dataset(collection.source, pairs=8)
        diff = report.get("median_color_diff")
        return diff is None or diff >= 0.01
    except Exception:  # noqa: BLE001 - no usable depth: keep view dependence
        return True


def derive_settings(config: GanConfig, collection) -> dict[str, Any]:
    """Values the data decides: pose prior, field of view (unless the config names them: ``pose_prior``,
    ``fov_deg``), box, background, bands, view dependence."""
    from anerf.models.gan.registry import model_spec

    aabb = collection.aabb
    bank = 0
    if config.pose_source == "data":
        if collection.poses is None:
            raise ValueError(f"{collection.source}: pose_source 'data' needs posed data (a prepared dataset or "
                             f"3D Chairs); this {collection.kind} collection has no camera poses")
        bank = int(collection.poses.shape[0])
    elif config.pose_source != "prior":
        raise ValueError(f"pose_source must be 'prior' or 'data', got {config.pose_source!r}")
    pose_prior = collection.pose_prior if config.pose_prior is None else config.pose_prior
    fov_x = float(collection.fov_x) if config.fov_deg is None else math.radians(config.fov_deg)
    return {"pose_prior": pose_prior, "fov_x": fov_x, "aabb": aabb.tolist(),
            "background": collection.background, "coord_scale": 1.0 / float(aabb.abs().max()),
            "pos_bands": int(config.field.pos_bands) if config.use_positional_encoding else 0,
            "view_dependent": model_spec(config.model).view_dependent_field and _view_dependent(config, collection),
            "pose_bank_size": bank, "foreground_fraction": foreground_fraction(collection)}


def foreground_fraction(collection, tolerance: float = 10.0 / 255.0) -> float | None:
    """Fraction of real pixels that differ from the collection's background colour by more than
    ``tolerance`` in some channel (``None`` without a known background)."""
    if collection.background is None:
        return None
    bg = torch.tensor(collection.background).reshape(1, 1, 1, 3)
    diff = (collection.images.float() / 255.0 - bg).abs().amax(-1)
    return round(float((diff > tolerance).float().mean()), 4)


def _optimizer(config: GanConfig, params, lr: float) -> torch.optim.Optimizer:
    if config.optimizer == "rmsprop":
        return torch.optim.RMSprop(params, lr=lr, alpha=0.99, eps=1e-8)
    if config.optimizer == "adam":
        return torch.optim.Adam(params, lr=lr, betas=tuple(config.adam_betas), eps=1e-8)
    raise ValueError(f"unknown optimizer {config.optimizer!r}; choose 'rmsprop' or 'adam'")


# ----------------------------------------------------------------------------- evaluation
class _Evaluator:
    """KID / MMD of a fixed set of EMA samples against a fixed set of real images."""

    def __init__(self, collection, config: GanConfig, feature_space: str = "random-conv") -> None:
        from anerf.eval.features import make_feature_extractor

        self.features = make_feature_extractor(feature_space)
        g = torch.Generator().manual_seed(config.seed + 12345)
        n = min(config.eval_samples, len(collection))
        idx = torch.randperm(len(collection), generator=g)[:n]
        real = (collection.batch(idx) + 1.0) * 0.5
        self.real_features = self.features(real)
        self.n = n
        self.latent_gen_seed = config.seed + 777
        self.feature_space = feature_space
        # silhouettes (posed collections): real masks at shared poses, built once (ray casting, seconds)
        self.reference = None
        from anerf.models.gan.registry import model_spec

        if collection.poses is not None and model_spec(config.model).posed:
            from anerf.eval.silhouette import build_reference

            try:
                self.reference = build_reference(collection, collection.resolution, views=8, seed=config.seed,
                                                 supersample=3)
            except (ValueError, OSError):  # meshes not recoverable: no silhouette curve
                self.reference = None

    def fakes(self, G: nn.Module, chunk: int, batch: int = 16) -> torch.Tensor:
        g = torch.Generator().manual_seed(self.latent_gen_seed)
        out = []
        with torch.no_grad():
            for start in range(0, self.n, batch):
                b = min(batch, self.n - start)
                zs, za = G.sample_latents(b, g)
                poses = G.sample_poses(b, g)
                out.append(G.render(zs, za, poses, None, training=False, chunk=chunk)["rgb"].clamp(0, 1))
        return torch.cat(out)

    def __call__(self, G: nn.Module, chunk: int) -> dict[str, float]:
        from anerf.eval.gan_metrics import kid, mmd_gaussian

        fake = self.features(self.fakes(G, chunk))
        k_mean, k_std = kid(self.real_features, fake, num_subsets=50, subset_size=min(self.n, 100),
                            generator=torch.Generator().manual_seed(0))
        mmd, _ = mmd_gaussian(self.real_features, fake)
        res = {"kid": float(k_mean), "kid_std": float(k_std), "mmd": float(mmd)}
        if self.reference is not None:
            from anerf.eval.silhouette import evaluate_silhouettes

            sil = evaluate_silhouettes(G, self.reference, n_per_view=max(2, self.n // self.reference.poses.shape[0]),
                                       seed=self.latent_gen_seed, chunk=chunk)
            if sil is not None:
                res.update({f"sil_{k}": v for k, v in sil.items()})
        return res


def _peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _save_grid(path: Path, images: torch.Tensor, cols: int) -> np.ndarray:
    """Write the grid PNG; returns it ``(H, W, 3)`` uint8."""
    from anerf.viz.image_grid import image_grid

    arr = images.clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy()
    grid = (image_grid(arr, cols=cols) * 255 + 0.5).astype(np.uint8)
    atomic_save_image(path, grid)
    return grid


# ----------------------------------------------------------------------------- training
def train(data_path: str | Path, out: str | Path, config: GanConfig, *, progress: bool = True,
          device: str | torch.device = "cpu", feature_space: str = "random-conv",
          on_log: Callable[[dict], None] | None = None, max_steps: int | None = None,
          dist_info=None, tensorboard: bool | None = None) -> dict[str, Any]:
    """Train (or resume) an adversarial run; returns the last logged record.

    Args:
        data_path: a prepared collection, a 3D Chairs tree or an image folder.
        out: run folder (resumes from ``out/checkpoints/latest.pt``).
        config: the run's :class:`~anerf.config.GanConfig` (a resumed run must use the same).
        device: where models and batches live (under torchrun: ``cuda`` means ``cuda:LOCAL_RANK``).
        feature_space: features of the KID / MMD evaluation (:mod:`anerf.eval.features`).
        on_log: called with every logged record (rank 0).
        max_steps: stop after this many steps in this call (tests; the run stays resumable).
        dist_info: a :class:`~anerf.train.distributed.DistInfo`; default: joined from torchrun's
            environment (one process when not launched by torchrun). See
            :mod:`anerf.train.distributed` for how the batch is split.
        tensorboard: event files in ``out`` (scalars of every logged step, the EMA generator's
            sample grid whenever it is drawn); ``None``: when the ``tensorboard`` package is installed.
    """
    from anerf.data.collections import load_collection
    from anerf.models.gan import registry
    from anerf.models.gan.generator import copy_for_ema, ema_update
    from anerf.models.gan.losses import (d_loss_nonsaturating, g_loss_nonsaturating, gaussian_blur, logit_stats,
                                     mode_seeking_loss, opacity_binary_prior, r1_penalty)
    from anerf.train import distributed as dd

    out = Path(out)
    info = dist_info if dist_info is not None else dd.init_distributed(device)
    device = info.device if info.enabled else torch.device(device)
    main = info.is_main
    registry.model_spec(config.model).normalize(config)  # what the model implies (gan2d: whole frames, no poses)
    config.validate()
    folder = RunFolder(out, "gan", gan_config_from_dict, info, tensorboard=tensorboard)
    folder.check(config, data_path)  # before any work; a refusal leaves the folder untouched
    dd.rank_slice(config.batch_size, info)  # the global batch must split evenly

    torch.manual_seed(config.seed)
    collection = load_collection(data_path, config.resolution, max_images=config.max_images)
    fingerprint = data_fingerprint(collection)
    folder.check_data(fingerprint)
    derived = derive_settings(config, collection)
    folder.start({"config": config.to_dict(), "derived": derived, "data": str(Path(data_path).resolve()),
                  "collection": collection.describe(), "world_size": info.world_size}, fingerprint)
    if main:
        (out / "samples").mkdir(exist_ok=True)
    G, D = registry.build_models(config, derived, pose_bank=collection.poses)
    G, D = G.to(device), D.to(device)
    full = config.full_frames
    if config.d_pose_conditioned and collection.poses is None:
        raise ValueError(f"{data_path}: a pose-conditioned discriminator needs posed data")
    dd.broadcast_module(G, info)
    dd.broadcast_module(D, info)
    G_ema = copy_for_ema(G)
    if config.compile and hasattr(G, "field"):
        # after the EMA copy (a deep copy of a compiled module would share its compiled call);
        # in place, so state_dict keys and checkpoints are unchanged; patch scales vary -> dynamic
        G.field.compile(dynamic=True)
    opt_g = _optimizer(config, G.parameters(), config.lr_g)
    opt_d = _optimizer(config, D.parameters(), config.lr_d)
    # gen: the global batch (same on every rank); render_gen: jitter and density noise (per rank)
    gen = torch.Generator().manual_seed(config.seed)
    render_gen = torch.Generator().manual_seed(config.seed + 1_000_003 + info.rank)
    evaluator = _Evaluator(collection, config, feature_space) if config.eval_every > 0 and main else None

    # fixed latents and poses of the sample grids
    fixed_gen = torch.Generator().manual_seed(config.seed + 1)
    n_fixed = 16
    fixed_z = G.sample_latents(n_fixed, fixed_gen)
    fixed_poses = G.sample_poses(n_fixed, fixed_gen)

    step, elapsed, best_kid = 0, 0.0, math.inf
    planned: int | None = planned_images(config)  # fixed after PLAN_WARMUP_STEPS timed steps for a time budget
    state = folder.resume()  # metrics.jsonl cut back to the checkpoint's step
    if state is not None:
        G.load_state_dict(state["G"])
        D.load_state_dict(state["D"])
        G_ema.load_state_dict(state["G_ema"])
        opt_g.load_state_dict(state["opt_g"])
        opt_d.load_state_dict(state["opt_d"])
        gen.set_state(state["generator"])
        if "render_generator" in state and state.get("world_size", 1) == info.world_size:
            render_gen.set_state(state["render_generator"])
        step, elapsed, best_kid = state["step"], state["elapsed"], state["best_kid"]
        planned = state.get("planned_images", planned)

    def checkpoint(is_best: bool = False) -> None:
        folder.save({
            "G": G.state_dict(), "D": D.state_dict(), "G_ema": G_ema.state_dict(), "opt_g": opt_g.state_dict(),
            "opt_d": opt_d.state_dict(), "generator": gen.get_state(), "render_generator": render_gen.get_state(),
            "world_size": info.world_size, "step": step, "elapsed": elapsed, "best_kid": best_kid,
            "planned_images": planned,
            "config": config.to_dict(), "derived": derived}, best=is_best)

    def log(rec: dict) -> None:
        if not main:
            return
        folder.log(rec)
        if on_log:
            on_log(rec)

    def evaluate() -> dict[str, float]:
        G_ema.eval()
        res = evaluator(G_ema, config.render_chunk)
        G_ema.train()
        return res

    def samples() -> None:
        if not main:
            return
        with torch.no_grad():
            img = G_ema.render(fixed_z[0], fixed_z[1], fixed_poses, None, training=False,
                               chunk=config.render_chunk)["rgb"]
        grid = _save_grid(out / "samples" / f"step_{step:07d}.png", img, cols=4)
        atomic_save_image(out / "samples" / "latest.png", grid)
        folder.log_image("samples", grid, step)

    if step == 0 and evaluator is not None:
        log({"step": 0, "seconds": 0.0, **evaluate()})  # the distance before training
        samples()

    autocast = (torch.autocast(device.type, dtype=torch.bfloat16) if config.precision == "bf16"
                else contextlib.nullcontext())
    budget = config.minutes * 60.0 if config.minutes is not None else math.inf
    last: dict[str, Any] = {}
    acc: dict[str, float] = {}
    n_acc, t_acc = 0, 0.0
    steps_this_call = 0
    first_dt = 0.0
    b, k = config.batch_size, config.patch_size
    mine = dd.rank_slice(b, info)
    pose_cond = config.d_pose_conditioned
    with_alpha = config.disc_alpha
    if with_alpha and collection.alphas is None:
        raise ValueError(f"{data_path}: disc_alpha needs object masks; a {collection.kind} collection has none "
                         "(use --preset chairs-tiny-rgb, or --set disc_alpha=false)")

    def d_input(out: dict) -> torch.Tensor:
        """What D sees of a render: colour in [-1, 1], plus the opacity as a 4th channel with disc_alpha."""
        rgb = out["rgb"].float()
        if with_alpha and "opacity" not in out:
            raise ValueError(f"disc_alpha: the {config.model} generator renders no opacity for D's silhouette channel "
                             "(use --set disc_alpha=false, or a preset without it such as chairs-tiny-rgb)")
        if with_alpha:
            rgb = torch.cat([rgb, out["opacity"].float()[:, None]], 1)
        return rgb * 2.0 - 1.0

    fake_opacity: dict[str, float] = {}  # of the last G batch (this rank), for the log
    d_gate: dict[str, float] = {}  # D's accuracy and whether it stepped, last step (d_accuracy_gate only)
    coverage_target = derived.get("foreground_fraction") if config.coverage_prior > 0 else None

    def d_call(x, poses, blur):
        x = gaussian_blur(x, blur)
        return D(x, poses) if pose_cond else D(x)
    # a time budget alone: show the iterations and their rate, not an ETA
    bar = progress_bar(total=progress_total(config), initial=step, desc="train", unit="it", disable=not (progress and main))

    def budget_spent() -> bool:  # this rank's view: iterations, time, a signal, or the caller's step cap
        return (config.iters is not None and step >= config.iters) or elapsed >= budget or stop.requested or (
            max_steps is not None and steps_this_call >= max_steps)

    def should_stop() -> bool:  # rank 0's clock and signals decide for everyone: all ranks stop at the same step
        return not folder.keep_going(not budget_spent())

    def batch_latents():
        zs, za = G.sample_latents(b, gen)
        poses = G.sample_poses(b, gen)
        if full:
            return zs[mine], za[mine], poses[mine], None
        grid = sample_patch_grid(b, k, s_min, s_max, generator=gen).to(device)
        return zs[mine], za[mine], poses[mine], grid[mine]

    def real_batch():
        idx = torch.randint(0, len(collection), (b,), generator=gen)[mine]
        images = collection.batch(idx, alpha=with_alpha).to(device)
        poses = collection.poses[idx].to(device) if collection.poses is not None else None
        if full:
            return images, poses, idx, None
        grid = sample_patch_grid(b, k, s_min, s_max, generator=gen).to(device)[mine]
        return sample_image_patches(images, grid), poses, idx, grid

    def adversarial_step(s_min, s_max, noise, blur, opacity_weight, d_step: bool = True):
        """One D step (``d_step``; skipped while D's accuracy exceeds ``d_accuracy_gate``) and one G step
        (Algorithm 1); returns the losses and the D logits (zeros for D without ``d_step``)."""
        loss_d = r1 = torch.zeros((), device=device)
        d_real = d_fake = torch.zeros(1, device=device)
        # ---- D step
        if d_step:
            real, real_poses, _, _ = real_batch()
            zs, za, poses, grid_fake = batch_latents()
            with torch.no_grad(), autocast:
                fake = d_input(G.render(zs, za, poses, grid_fake, raw_noise_std=noise, generator=render_gen))
            do_r1 = config.r1_weight > 0 and step % max(1, config.r1_every) == 0
            real.requires_grad_(do_r1)
            D.requires_grad_(True)
            d_real = d_call(real, real_poses, blur)
            d_fake = d_call(fake, poses, blur)
            loss_d = d_loss_nonsaturating(d_real, d_fake)
            if do_r1:
                r1 = r1_penalty(d_real, real)
                loss_d = loss_d + config.r1_weight * max(1, config.r1_every) * r1
            update_d = True
            if config.d_accuracy_gate is not None:  # Platonic GAN: D learns only while it is not winning
                accuracy = torch.tensor([logit_stats(d_real.detach(), d_fake.detach())["accuracy"]],
                                        dtype=torch.float64, device=device)
                accuracy = float(dd.all_reduce_mean(accuracy, info).item())  # one decision for every rank
                update_d = accuracy <= config.d_accuracy_gate
                d_gate.update(d_accuracy=accuracy, d_updated=float(update_d))
            if update_d:
                opt_d.zero_grad(set_to_none=True)
                loss_d.backward()
                dd.average_gradients(D, info)
                opt_d.step()
        # ---- G step
        zs, za, poses, grid_fake = batch_latents()
        D.requires_grad_(False)
        with autocast:
            out = G.render(zs, za, poses, grid_fake, raw_noise_std=noise, generator=render_gen)
        g_logits = d_call(d_input(out), poses, blur)
        loss_g = g_loss_nonsaturating(g_logits)
        opacity = out.get("opacity")
        if opacity is not None:
            o = opacity.detach()
            fake_opacity["mean"] = float(o.mean())
            fake_opacity["semi"] = float(((o > 0.05) & (o < 0.95)).float().mean())
        if opacity_weight > 0 and opacity is not None:
            loss_g = loss_g + opacity_weight * opacity_binary_prior(opacity)
        if coverage_target is not None and opacity is not None:
            loss_g = loss_g + config.coverage_prior * (opacity.mean() - coverage_target) ** 2
        if "regularizer" in out:  # the generator's own terms (e.g. the tri-planes' total variation)
            loss_g = loss_g + out["regularizer"]
        if config.mode_seeking > 0:
            shown = out["rgb"] if opacity is None else torch.cat([out["rgb"], opacity[:, None]], 1)
            loss_g = loss_g + config.mode_seeking * mode_seeking_loss(shown.float(), torch.cat([zs, za], 1))
        opt_g.zero_grad(set_to_none=True)
        loss_g.backward()
        dd.average_gradients(G, info)
        opt_g.step()
        return loss_g, loss_d, r1, d_real, d_fake

    def reconstruction_step(s_min, s_max, noise):
        """Ablation without a discriminator: random codes at real views' poses, MSE to those views."""
        real, _, idx, grid = real_batch()
        zs, za, _, _ = batch_latents()
        with autocast:
            fake = G(zs, za, collection.poses[idx].to(device), grid, raw_noise_std=noise, generator=render_gen).float()
        loss = torch.mean((fake - real) ** 2)
        opt_g.zero_grad(set_to_none=True)
        loss.backward()
        dd.average_gradients(G, info)
        opt_g.step()
        return loss

    if not config.adversarial and collection.poses is None:
        raise ValueError(f"{data_path}: --no-adversarial needs posed data (a prepared dataset or 3D Chairs); "
                         f"this is a {collection.kind} collection without camera poses")

    with stop_on_signals() as stop:  # SIGINT / SIGTERM: checkpoint and stop
        while not should_stop():
            t0 = time.perf_counter()
            progress = min(1.0, step * b / planned) if planned else 0.0
            s_min, s_max = patch_scale_bounds(config, step)
            noise = density_noise_at(config, step, progress)
            blur = blur_sigma_at(config, progress)
            opacity_weight = opacity_prior_at(config, progress)
            for g in (G, G_ema):
                set_pe_progress(g, pe_progress_at(config, step, progress), progress)
            if config.adversarial:
                loss_g, loss_d, r1, d_real, d_fake = adversarial_step(s_min, s_max, noise, blur, opacity_weight)
                for _ in range(max(1, config.g_steps) - 1):  # HoloGAN: more G steps per D step
                    loss_g = adversarial_step(s_min, s_max, noise, blur, opacity_weight, d_step=False)[0]
            else:
                loss_g = reconstruction_step(s_min, s_max, noise)
                loss_d = r1 = torch.zeros((), device=device)
                d_real = d_fake = torch.zeros(1, device=device)
            ema_decay = ema_decay_at(config, (step + 1) * b)
            ema_update(G_ema, G, ema_decay)
            step += 1
            steps_this_call += 1
            dt = time.perf_counter() - t0
            elapsed += dt
            if planned is None and step >= PLAN_WARMUP_STEPS + 1:
                # the time budget's length in images, from the rate of the steps after the first
                # (the first pays one-off allocations); rank 0's estimate is everyone's
                rate = torch.tensor([(elapsed - first_dt) / max(1, step - 1)], dtype=torch.float64)
                if info.enabled:
                    rate = rate.to(device)
                    torch.distributed.broadcast(rate, src=0)
                planned = planned_images(config, float(rate.item()))
            if step == 1:
                first_dt = dt
            t_acc += dt
            n_acc += 1
            stats = logit_stats(d_real.detach(), d_fake.detach())
            values = torch.tensor([float(loss_d.detach()), float(loss_g.detach()), float(r1.detach()),
                                   float(stats["d_real"]), float(stats["d_fake"])], dtype=torch.float64)
            values = dd.all_reduce_mean(values.to(device), info).cpu()  # the global batch's means
            for key, val in zip(("d_loss", "g_loss", "r1", "d_real", "d_fake"), values.tolist()):
                acc[key] = acc.get(key, 0.0) + val
            bar.update(1)
            finished = budget_spent()
            # an interrupted run checkpoints at once (a scheduler's grace period is short); no final eval
            eval_now = config.eval_every > 0 and (step % config.eval_every == 0 or finished) and not stop.requested
            if step % config.log_every == 0 or eval_now or finished:
                rec = {"step": step, "seconds": round(elapsed, 3), **{kk: v / n_acc for kk, v in acc.items()},
                       "it_per_s": n_acc / max(t_acc, 1e-9), "s_per_it": t_acc / n_acc, "patch_scale_min": s_min,
                       "density_noise": noise, "images": step * b, "planned_images": planned, "progress": progress,
                       "blur_sigma": blur, "ema_decay": ema_decay, "opacity_prior": opacity_weight,
                       **{f"train_opacity_{kk}": v for kk, v in fake_opacity.items()}, **d_gate,
                       "peak_memory_mb": round(_peak_memory_mb(device), 1),
                       "world_size": info.world_size}
                # the last step's raw values too: a resumed run must reproduce them exactly
                rec["last_d_loss"], rec["last_g_loss"] = values[0].item(), values[1].item()
                is_best = False
                if eval_now and evaluator is not None:
                    rec.update(evaluate())
                    is_best = rec["kid"] < best_kid
                    best_kid = min(best_kid, rec["kid"])
                log(rec)
                bar.set_postfix(d=f"{rec['d_loss']:.3f}", g=f"{rec['g_loss']:.3f}",
                                kid=f"{rec.get('kid', float('nan')):.4f}")
                last = rec
                acc, n_acc, t_acc = {}, 0, 0.0
                if eval_now:
                    checkpoint(is_best)
            if step % config.sample_every == 0 or finished or eval_now:  # a grid beside every evaluation
                samples()
            if step % config.checkpoint_every == 0 and not eval_now:
                checkpoint()
    bar.close()
    checkpoint()
    samples()
    folder.close()
    if dist_info is None:  # the group this call joined: every rank leaves it together
        dd.shutdown_distributed(info)
    return {**last, "step": step, "seconds": elapsed, "best_kid": best_kid, "derived": derived,
            "interrupted": stop.requested, "signal": stop.name}


def data_fingerprint(collection) -> dict[str, Any]:
    """What a resumed run checks its data against: the collection's description, its path aside."""
    return {k: v for k, v in collection.describe().items() if k != "source"}
