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
import json
import math
import resource
import signal
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from anerf.config import GanConfig, gan_config_from_dict
from anerf.geometry import Intrinsics, sample_image_patches, sample_patch_grid
from anerf.io import atomic_save_image, atomic_write_json
from anerf.train.checkpoints import latest_checkpoint, load_checkpoint, save_checkpoint

__all__ = ["build_generator", "build_discriminator", "train", "load_run", "patch_scale_bounds", "density_noise_at",
           "GanRun"]


# ----------------------------------------------------------------------------- schedules
def patch_scale_bounds(config: GanConfig, step: int) -> tuple[float, float]:
    """``(s_min, s_max)`` of the patch scale at ``step``: GRAF's ``s_min = max_scale * exp(-k * anneal)``
    with ``k = 3 step / 1000`` (GRAF steps ``k`` every 1000 iterations; continuous here, the same curve),
    floored at ``min_scale``."""
    k = 3.0 * step / 1000.0
    s_min = max(config.min_scale, config.max_scale * math.exp(-k * config.scale_anneal))
    return min(s_min, config.max_scale), config.max_scale


def pe_progress_at(config: GanConfig, step: int) -> float:
    """Coarse-to-fine progress of the positional encoding (1: every band)."""
    return 1.0 if config.pe_warmup_steps <= 0 else min(1.0, step / config.pe_warmup_steps)


def _set_pe_progress(G: nn.Module, progress: float) -> None:
    field = getattr(G, "field", None)
    if field is not None and hasattr(field, "set_progress"):
        field.set_progress(progress)


def density_noise_at(config: GanConfig, step: int) -> float:
    """Density noise std, decaying linearly to 0 over ``density_noise_steps``."""
    if config.density_noise <= 0 or config.density_noise_steps <= 0:
        return 0.0
    return config.density_noise * max(0.0, 1.0 - step / config.density_noise_steps)


# ----------------------------------------------------------------------------- models
class Gan2dGenerator(nn.Module):
    """The 2D baseline behind the generator interface: poses are ignored, patches are resampled."""

    def __init__(self, config: GanConfig) -> None:
        super().__init__()
        from anerf.models.gan2d import ResNetGenerator

        self.net = ResNetGenerator(latent_dim=config.shape_dim + config.appearance_dim, resolution=config.resolution,
                                   base_channels=config.gan2d_channels)
        self.shape_dim, self.appearance_dim = config.shape_dim, config.appearance_dim
        self.register_buffer("anchor", torch.zeros(()))  # device of the module
        self._res = config.resolution

    @property
    def resolution(self) -> tuple[int, int]:
        return self._res, self._res

    def sample_latents(self, n: int, generator: torch.Generator | None = None):
        z = torch.randn(n, self.shape_dim + self.appearance_dim, generator=generator).to(self.anchor.device)
        return z[:, :self.shape_dim], z[:, self.shape_dim:]

    def sample_poses(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        return torch.eye(4).expand(n, 4, 4).to(self.anchor.device)

    def render(self, z_shape, z_app, c2w, grid=None, *, raw_noise_std=0.0, generator=None, training=True, chunk=None):
        img = self.net(torch.cat([z_shape, z_app], -1))
        if grid is not None:
            img = sample_image_patches(img, grid)
        rgb = (img + 1.0) * 0.5
        b, _, h, w = rgb.shape
        return {"rgb": rgb, "depth": None, "opacity": None,
                "samples_evaluated": torch.zeros((), dtype=torch.float64)}

    def forward(self, z_shape, z_app, c2w, grid=None, raw_noise_std=0.0, generator=None):
        return self.render(z_shape, z_app, c2w, grid)["rgb"] * 2.0 - 1.0


def _view_dependent(config: GanConfig, collection) -> bool:
    flag = config.field.view_dependent
    if flag != "auto":
        return bool(flag)
    if collection.kind != "prepared":
        return True
    try:  # same surface point, same colour in every view -> Lambertian, no view dependence
        from anerf.eval.multiview import check_dataset

        report = check_dataset(collection.source, pairs=8)
        diff = report.get("median_color_diff")
        return diff is None or diff >= 0.01
    except Exception:  # noqa: BLE001 - no usable depth: keep view dependence
        return True


def build_generator(config: GanConfig, collection, derived: dict[str, Any] | None = None) -> nn.Module:
    """The generator of a run (ANeRF or the 2D baseline) from its config and the data."""
    if config.model == "gan2d":
        return Gan2dGenerator(config)
    if config.model != "anerf":
        raise ValueError(f"unknown model {config.model!r}; choose 'anerf' or 'gan2d'")
    import anerf.data.parsers  # noqa: F401 - registers the data-defined pose samplers ("chairs3d")
    from anerf.geometry import make_pose_sampler
    from anerf.models.field import RadianceField
    from anerf.models.generator import RadianceGenerator
    from anerf.models.pipeline import RenderSettings

    derived = derived or derive_settings(config, collection)
    f = config.field
    field = RadianceField(pos_bands=derived["pos_bands"], dir_bands=f.dir_bands, width=f.width, depth=f.depth,
                          skips=tuple(f.skips), color_width=f.color_width,
                          shape_dim=config.shape_dim if config.use_latent else 0,
                          appearance_dim=config.appearance_dim if config.use_latent else 0,
                          view_dependent=derived["view_dependent"], density_activation=f.density_activation,
                          coord_scale=derived["coord_scale"])
    res = config.resolution
    intr = Intrinsics.from_fov(derived["fov_x"], res, res)
    sampler = make_pose_sampler(derived["pose_prior"]["name"], **derived["pose_prior"]["options"])
    settings = RenderSettings(num_samples=config.num_samples, num_importance=config.num_importance)
    bg = derived["background"]
    return RadianceGenerator(field, intr, sampler, torch.tensor(derived["aabb"]), settings,
                             background=None if bg is None else torch.tensor(bg))


def build_discriminator(config: GanConfig) -> nn.Module:
    if config.model == "gan2d":
        from anerf.models.gan2d import ResNetDiscriminator

        return ResNetDiscriminator(resolution=config.patch_size, base_channels=config.gan2d_channels)
    from anerf.models.discriminator import PatchDiscriminator

    return PatchDiscriminator(config.patch_size, base_channels=config.disc_channels,
                              max_channels=config.disc_max_channels, norm=config.disc_norm)


def derive_settings(config: GanConfig, collection) -> dict[str, Any]:
    """Values the data decides: pose prior, field of view, box, background, bands, view dependence."""
    aabb = collection.aabb
    return {"pose_prior": collection.pose_prior, "fov_x": float(collection.fov_x), "aabb": aabb.tolist(),
            "background": collection.background, "coord_scale": 1.0 / float(aabb.abs().max()),
            "pos_bands": int(config.field.pos_bands) if config.use_positional_encoding else 0,
            "view_dependent": _view_dependent(config, collection) if config.model == "anerf" else False}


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
        return {"kid": float(k_mean), "kid_std": float(k_std), "mmd": float(mmd)}


# ----------------------------------------------------------------------------- run folder
class GanRun:
    """The models of a run, rebuilt from ``RUN/config.json`` (+ a checkpoint)."""

    def __init__(self, config: GanConfig, derived: dict[str, Any], collection=None) -> None:
        self.config, self.derived = config, derived
        self.G = build_generator(config, collection, derived)
        self.D = build_discriminator(config)
        from anerf.models.generator import copy_for_ema

        self.G_ema = copy_for_ema(self.G)


def load_run(run: str | Path, checkpoint: str = "latest") -> tuple[GanRun, dict[str, Any]]:
    """Rebuild a run's models and load ``checkpoints/<checkpoint>.pt``; returns the run and config.json."""
    run = Path(run)
    cfg_path = run / "config.json"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{run}: no config.json (not an anerf train run)")
    saved = json.loads(cfg_path.read_text())
    if saved.get("kind") != "gan":
        raise ValueError(f"{cfg_path}: not an adversarial run (field 'kind' is {saved.get('kind')!r})")
    config = gan_config_from_dict(saved["config"])
    r = GanRun(config, saved["derived"])
    ckpt = run / "checkpoints" / f"{checkpoint}.pt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"{ckpt}: no checkpoint")
    state = load_checkpoint(ckpt)
    r.G.load_state_dict(state["G"])
    r.G_ema.load_state_dict(state["G_ema"])
    r.D.load_state_dict(state["D"])
    saved["step"] = state["step"]
    for g in (r.G, r.G_ema):
        _set_pe_progress(g, pe_progress_at(config, state["step"]))
    return r, saved


def _peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _save_grid(path: Path, images: torch.Tensor, cols: int) -> None:
    from anerf.viz.image_grid import image_grid

    arr = images.clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy()
    atomic_save_image(path, (image_grid(arr, cols=cols) * 255 + 0.5).astype(np.uint8))


@contextlib.contextmanager
def _stop_on_signals(flag: dict):
    """SIGINT / SIGTERM set ``flag["stop"]``; the loop checkpoints and returns."""
    def handler(signum, frame):  # noqa: ARG001
        flag["stop"] = True

    previous = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    except ValueError:  # not the main thread: no handlers
        previous = {}
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


# ----------------------------------------------------------------------------- training
def train(data_path: str | Path, out: str | Path, config: GanConfig, *, progress: bool = True,
          device: str | torch.device = "cpu", feature_space: str = "random-conv",
          on_log: Callable[[dict], None] | None = None, max_steps: int | None = None,
          dist_info=None) -> dict[str, Any]:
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
    """
    from anerf.data.collections import load_collection
    from anerf.models.generator import copy_for_ema, ema_update
    from anerf.models.losses import d_loss_nonsaturating, g_loss_nonsaturating, logit_stats, r1_penalty
    from anerf.train import distributed as dd

    out = Path(out)
    info = dist_info if dist_info is not None else dd.init_distributed(device)
    device = info.device if info.enabled else torch.device(device)
    main = info.is_main
    cfg_path = out / "config.json"
    if cfg_path.is_file():
        saved = gan_config_from_dict(json.loads(cfg_path.read_text())["config"])
        if saved.to_dict() != config.to_dict():
            diff = [k for k in config.to_dict() if config.to_dict()[k] != saved.to_dict().get(k)]
            raise ValueError(f"{out} holds a run with another config (differs in: {', '.join(diff)}); "
                             "use the same options to resume, or another --out")
    if config.patch_size > config.resolution:
        raise ValueError(f"patch_size {config.patch_size} exceeds the resolution {config.resolution}")
    dd.rank_slice(config.batch_size, info)  # the global batch must split evenly

    torch.manual_seed(config.seed)
    collection = load_collection(data_path, config.resolution, max_images=config.max_images)
    derived = derive_settings(config, collection)
    if main:
        (out / "checkpoints").mkdir(parents=True, exist_ok=True)
        (out / "samples").mkdir(exist_ok=True)
        atomic_write_json(cfg_path, {"kind": "gan", "config": config.to_dict(), "derived": derived,
                                     "data": str(data_path), "collection": collection.describe(),
                                     "world_size": info.world_size})
    G = build_generator(config, collection, derived).to(device)
    if not config.perturb and hasattr(G, "settings"):
        from dataclasses import replace

        G.settings = replace(G.settings, perturb=False)
    D = build_discriminator(config).to(device)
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
    ckpt = latest_checkpoint(out / "checkpoints")
    if ckpt is not None:
        state = load_checkpoint(ckpt)
        G.load_state_dict(state["G"])
        D.load_state_dict(state["D"])
        G_ema.load_state_dict(state["G_ema"])
        opt_g.load_state_dict(state["opt_g"])
        opt_d.load_state_dict(state["opt_d"])
        gen.set_state(state["generator"])
        if "render_generator" in state and state.get("world_size", 1) == info.world_size:
            render_gen.set_state(state["render_generator"])
        step, elapsed, best_kid = state["step"], state["elapsed"], state["best_kid"]

    def checkpoint(is_best: bool = False) -> None:
        if not main:
            return
        save_checkpoint(out / "checkpoints", {
            "G": G.state_dict(), "D": D.state_dict(), "G_ema": G_ema.state_dict(), "opt_g": opt_g.state_dict(),
            "opt_d": opt_d.state_dict(), "generator": gen.get_state(), "render_generator": render_gen.get_state(),
            "world_size": info.world_size, "step": step, "elapsed": elapsed, "best_kid": best_kid,
            "config": config.to_dict(), "derived": derived}, best=is_best)

    metrics_path = out / "metrics.jsonl"

    def log(rec: dict) -> None:
        if not main:
            return
        with metrics_path.open("a") as fh:
            fh.write(json.dumps(rec) + "\n")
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
        _save_grid(out / "samples" / f"step_{step:07d}.png", img, cols=4)
        _save_grid(out / "samples" / "latest.png", img, cols=4)

    if step == 0 and evaluator is not None:
        log({"step": 0, "seconds": 0.0, **evaluate()})  # the distance before training
        samples()

    autocast = (torch.autocast(device.type, dtype=torch.bfloat16) if config.precision == "bf16"
                else contextlib.nullcontext())
    budget = config.minutes * 60.0 if config.minutes is not None else math.inf
    stop = {"stop": False}
    last: dict[str, Any] = {}
    acc: dict[str, float] = {}
    n_acc, t_acc = 0, 0.0
    steps_this_call = 0
    b, k = config.batch_size, config.patch_size
    mine = dd.rank_slice(b, info)
    # a time budget: show the iterations and their rate, not an ETA for the placeholder iteration cap
    total = None if config.minutes is not None and config.iters >= 10**8 else config.iters
    bar = tqdm(total=total, initial=step, desc="train", unit="it", disable=not (progress and main))

    def should_stop() -> bool:
        flag = step >= config.iters or elapsed >= budget or stop["stop"] or (
            max_steps is not None and steps_this_call >= max_steps)
        if info.enabled:  # rank 0's clock decides for everyone, so all ranks stop at the same step
            t = torch.tensor([float(flag)], device=device)
            torch.distributed.broadcast(t, src=0)
            flag = bool(t.item())
        return flag

    def batch_latents():
        zs, za = G.sample_latents(b, gen)
        poses = G.sample_poses(b, gen)
        grid = sample_patch_grid(b, k, s_min, s_max, generator=gen).to(device)
        return zs[mine], za[mine], poses[mine], grid[mine]

    def adversarial_step(s_min, s_max, noise):
        """One D step and one G step (Algorithm 1); returns the losses and the D logits."""
        # ---- D step
        idx = torch.randint(0, len(collection), (b,), generator=gen)[mine]
        grid_real = sample_patch_grid(b, k, s_min, s_max, generator=gen).to(device)[mine]
        real = sample_image_patches(collection.batch(idx).to(device), grid_real)
        zs, za, poses, grid_fake = batch_latents()
        with torch.no_grad(), autocast:
            fake = G(zs, za, poses, grid_fake, raw_noise_std=noise, generator=render_gen).float()
        do_r1 = config.r1_weight > 0 and step % max(1, config.r1_every) == 0
        real.requires_grad_(do_r1)
        D.requires_grad_(True)
        d_real = D(real)
        d_fake = D(fake)
        loss_d = d_loss_nonsaturating(d_real, d_fake)
        r1 = torch.zeros((), device=device)
        if do_r1:
            r1 = r1_penalty(d_real, real)
            loss_d = loss_d + config.r1_weight * max(1, config.r1_every) * r1
        opt_d.zero_grad(set_to_none=True)
        loss_d.backward()
        dd.average_gradients(D, info)
        opt_d.step()
        # ---- G step
        zs, za, poses, grid_fake = batch_latents()
        D.requires_grad_(False)
        with autocast:
            fake = G(zs, za, poses, grid_fake, raw_noise_std=noise, generator=render_gen).float()
        g_logits = D(fake)
        loss_g = g_loss_nonsaturating(g_logits)
        opt_g.zero_grad(set_to_none=True)
        loss_g.backward()
        dd.average_gradients(G, info)
        opt_g.step()
        return loss_g, loss_d, r1, d_real, d_fake

    def reconstruction_step(s_min, s_max, noise):
        """Ablation without a discriminator: random codes at real views' poses, MSE to those views."""
        idx = torch.randint(0, len(collection), (b,), generator=gen)[mine]
        grid = sample_patch_grid(b, k, s_min, s_max, generator=gen).to(device)[mine]
        real = sample_image_patches(collection.batch(idx).to(device), grid)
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

    with _stop_on_signals(stop):
        while not should_stop():
            t0 = time.perf_counter()
            s_min, s_max = patch_scale_bounds(config, step)
            noise = density_noise_at(config, step)
            for g in (G, G_ema):
                _set_pe_progress(g, pe_progress_at(config, step))
            if config.adversarial:
                loss_g, loss_d, r1, d_real, d_fake = adversarial_step(s_min, s_max, noise)
            else:
                loss_g = reconstruction_step(s_min, s_max, noise)
                loss_d = r1 = torch.zeros((), device=device)
                d_real = d_fake = torch.zeros(1, device=device)
            ema_update(G_ema, G, config.ema_decay)
            step += 1
            steps_this_call += 1
            dt = time.perf_counter() - t0
            elapsed += dt
            t_acc += dt
            n_acc += 1
            stats = logit_stats(d_real.detach(), d_fake.detach())
            values = torch.tensor([float(loss_d.detach()), float(loss_g.detach()), float(r1.detach()),
                                   float(stats["d_real"]), float(stats["d_fake"])], dtype=torch.float64)
            values = dd.all_reduce_mean(values.to(device), info).cpu()  # the global batch's means
            for key, val in zip(("d_loss", "g_loss", "r1", "d_real", "d_fake"), values.tolist()):
                acc[key] = acc.get(key, 0.0) + val
            bar.update(1)
            finished = step >= config.iters or elapsed >= budget or stop["stop"] or (
                max_steps is not None and steps_this_call >= max_steps)
            # an interrupted run checkpoints at once (a scheduler's grace period is short); no final eval
            eval_now = config.eval_every > 0 and (step % config.eval_every == 0 or finished) and not stop["stop"]
            if step % config.log_every == 0 or eval_now or finished:
                rec = {"step": step, "seconds": round(elapsed, 3), **{kk: v / n_acc for kk, v in acc.items()},
                       "it_per_s": n_acc / max(t_acc, 1e-9), "s_per_it": t_acc / n_acc, "patch_scale_min": s_min,
                       "density_noise": noise, "peak_memory_mb": round(_peak_memory_mb(device), 1),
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
            if step % config.sample_every == 0 or finished:
                samples()
            if step % config.checkpoint_every == 0 and not eval_now:
                checkpoint()
    bar.close()
    checkpoint()
    samples()
    return {**last, "step": step, "seconds": elapsed, "best_kid": best_kid, "derived": derived,
            "interrupted": stop["stop"]}
