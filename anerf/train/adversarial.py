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

import math
import resource
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from anerf.config import GanConfig, gan_config_from_dict
from anerf.io import atomic_save_image
from anerf.models.gan.settings import GanSettings
from anerf.train.gan_evaluation import SampleEvaluator
from anerf.train.gan_schedules import (PLAN_WARMUP_STEPS, Schedules, ema_decay_at, pe_progress_at, planned_images,
                                       schedules_at, set_pe_progress)
from anerf.train.gan_steps import GanSteps
from anerf.train.loop import TrainingLoop
from anerf.train.run_folder import RunFolder

__all__ = ["train", "derive_settings", "foreground_fraction", "data_fingerprint"]


# ----------------------------------------------------------------------------- models
def _view_dependent(config: GanConfig, collection) -> bool:
    flag = config.field.view_dependent
    if flag != "auto":
        return bool(flag)
    if collection.kind != "prepared":
        return True
    from anerf.eval.dataset_check import needs_view_dependence

    return needs_view_dependence(collection.source)


def derive_settings(config: GanConfig, collection) -> GanSettings:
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
    return GanSettings(
        pose_prior=pose_prior, fov_x=fov_x, aabb=aabb.tolist(), background=collection.background,
        coord_scale=1.0 / float(aabb.abs().max()),
        pos_bands=int(config.field.pos_bands) if config.use_positional_encoding else 0,
        view_dependent=model_spec(config.model).view_dependent_field and _view_dependent(config, collection),
        pose_bank_size=bank, foreground_fraction=foreground_fraction(collection))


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
class _GanRun:
    """One adversarial run's state between its steps: the collection, G, D, the EMA generator, optimisers,
    random generators, the evaluator and the fixed latents of the sample grids; where the run stands (step,
    training time) is its :class:`TrainingLoop`'s (``loop``, set by :func:`train`)."""

    def __init__(self, config: GanConfig, data_path, out: Path, folder: RunFolder, info, device,
                 feature_space: str) -> None:
        from anerf.data.collections import load_collection
        from anerf.models.gan import registry
        from anerf.models.gan.generator import copy_for_ema
        from anerf.train import distributed as dd

        self.config, self.out, self.folder, self.info, self.device = config, out, folder, info, device
        main = info.is_main
        torch.manual_seed(config.seed)
        self.collection = collection = load_collection(data_path, config.resolution, max_images=config.max_images)
        # the local discriminator's real patches come from the same images at the finer resolution
        self.local_collection = (load_collection(data_path, config.local_resolution, max_images=config.max_images)
                                 if config.disc_local_scale > 0 else None)
        fingerprint = data_fingerprint(collection)
        folder.check_data(fingerprint)
        self.derived = derive_settings(config, collection)
        folder.start({"config": config.to_dict(), "derived": self.derived.to_dict(), "data": str(Path(data_path).resolve()),
                      "collection": collection.describe(), "world_size": info.world_size}, fingerprint)
        if main:
            (out / "samples").mkdir(exist_ok=True)
        G, D = registry.build_models(config, self.derived, pose_bank=collection.poses)
        self.G, self.D = G, D = G.to(device), D.to(device)
        if config.d_pose_conditioned and collection.poses is None:
            raise ValueError(f"{data_path}: a pose-conditioned discriminator needs posed data")
        dd.broadcast_module(G, info)
        dd.broadcast_module(D, info)
        self.G_ema = copy_for_ema(G)
        if config.compile and hasattr(G, "field"):
            # after the EMA copy (a deep copy of a compiled module would share its compiled call);
            # in place, so state_dict keys and checkpoints are unchanged; patch scales vary -> dynamic
            G.field.compile(dynamic=True)
        self.opt_g = _optimizer(config, G.parameters(), config.lr_g)
        self.opt_d = _optimizer(config, D.parameters(), config.lr_d)
        # gen: the global batch (same on every rank); render_gen: jitter and density noise (per rank)
        self.gen = torch.Generator().manual_seed(config.seed)
        self.render_gen = torch.Generator().manual_seed(config.seed + 1_000_003 + info.rank)
        self.evaluator = SampleEvaluator(collection, config, feature_space) if config.eval_every > 0 and main else None
        # fixed latents and poses of the sample grids
        fixed_gen = torch.Generator().manual_seed(config.seed + 1)
        self.fixed_z = G.sample_latents(16, fixed_gen)
        self.fixed_poses = G.sample_poses(16, fixed_gen)
        self.best_kid = math.inf
        self.loop: TrainingLoop | None = None
        self.planned: int | None = planned_images(config)  # fixed after PLAN_WARMUP_STEPS timed steps for a time budget

    def restore(self, state: dict[str, Any] | None) -> tuple[int, float]:
        """Continue from a checkpoint (``None``: a new run); returns the step and training time to go on from."""
        if state is None:
            return 0, 0.0
        self.G.load_state_dict(state["G"])
        self.D.load_state_dict(state["D"])
        self.G_ema.load_state_dict(state["G_ema"])
        self.opt_g.load_state_dict(state["opt_g"])
        self.opt_d.load_state_dict(state["opt_d"])
        self.gen.set_state(state["generator"])
        if "render_generator" in state and state.get("world_size", 1) == self.info.world_size:
            self.render_gen.set_state(state["render_generator"])
        self.best_kid = state["best_kid"]
        self.planned = state.get("planned_images", self.planned)
        return state["step"], state["elapsed"]

    def checkpoint(self, is_best: bool = False) -> None:
        self.folder.save({
            "G": self.G.state_dict(), "D": self.D.state_dict(), "G_ema": self.G_ema.state_dict(),
            "opt_g": self.opt_g.state_dict(), "opt_d": self.opt_d.state_dict(), "generator": self.gen.get_state(),
            "render_generator": self.render_gen.get_state(), "world_size": self.info.world_size, "step": self.loop.step,
            "elapsed": self.loop.elapsed, "best_kid": self.best_kid, "planned_images": self.planned,
            "config": self.config.to_dict(), "derived": self.derived.to_dict()}, best=is_best)

    def evaluate(self) -> dict[str, float]:
        self.G_ema.eval()
        res = self.evaluator(self.G_ema, self.config.render_chunk)
        self.G_ema.train()
        return res

    def samples(self, step: int) -> None:
        """The EMA generator's grid of the fixed latents and poses at ``step`` (rank 0)."""
        if not self.info.is_main:
            return
        with torch.no_grad():
            img = self.G_ema.render(self.fixed_z[0], self.fixed_z[1], self.fixed_poses, None, training=False,
                                    chunk=self.config.render_chunk)["rgb"]
        grid = _save_grid(self.out / "samples" / f"step_{step:07d}.png", img, cols=4)
        atomic_save_image(self.out / "samples" / "latest.png", grid)
        self.folder.log_image("samples", grid, step)

    def plan(self, first_dt: float) -> None:
        """A time budget's length in images, from the rate of the timed steps after the first (which pays
        one-off allocations); rank 0's estimate is everyone's."""
        step, elapsed = self.loop.step, self.loop.elapsed
        if self.planned is not None or step < PLAN_WARMUP_STEPS + 1:
            return
        rate = torch.tensor([(elapsed - first_dt) / max(1, step - 1)], dtype=torch.float64)
        if self.info.enabled:
            rate = rate.to(self.device)
            torch.distributed.broadcast(rate, src=0)
        self.planned = planned_images(self.config, float(rate.item()))


def _log_record(run: _GanRun, steps: GanSteps, s: Schedules, means: dict[str, float], n_steps: int, seconds: float,
                ema_decay: float, last: torch.Tensor) -> dict[str, Any]:
    """The metrics.jsonl record of the steps since the last one (``means``: their global-batch means)."""
    rec = {"step": run.loop.step, "seconds": round(run.loop.elapsed, 3), **{k: v / n_steps for k, v in means.items()},
           "it_per_s": n_steps / max(seconds, 1e-9), "s_per_it": seconds / n_steps, "patch_scale_min": s.s_min,
           "density_noise": s.density_noise, "images": run.loop.step * run.config.batch_size,
           "planned_images": run.planned, "progress": s.progress, "blur_sigma": s.blur_sigma, "ema_decay": ema_decay,
           "opacity_prior": s.opacity_prior,
           **({"local_weight": s.local_weight} if run.config.disc_local_scale > 0 else {}),
           **{f"train_opacity_{k}": v for k, v in steps.fake_opacity.items()},
           **steps.d_gate, **steps.local_stats, "peak_memory_mb": round(_peak_memory_mb(run.device), 1),
           "world_size": run.info.world_size}
    # the last step's raw values too: a resumed run must reproduce them exactly
    rec["last_d_loss"], rec["last_g_loss"] = last[0].item(), last[1].item()
    return rec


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
    from anerf.models.gan import registry
    from anerf.models.gan.generator import ema_update
    from anerf.models.gan.losses import logit_stats
    from anerf.train import distributed as dd

    out = Path(out)
    info = dist_info if dist_info is not None else dd.init_distributed(device)
    device = info.device if info.enabled else torch.device(device)
    main = info.is_main
    registry.model_spec(config.model).normalize(config)  # what the model implies (gan2d: whole frames, no poses)
    config.validate()
    folder = RunFolder(out, "gan", gan_config_from_dict, info, tensorboard=tensorboard)
    folder.check(config, data_path)  # before any work; a refusal leaves the folder untouched
    mine = dd.rank_slice(config.batch_size, info)  # the global batch must split evenly
    run = _GanRun(config, data_path, out, folder, info, device, feature_space)
    step, elapsed = run.restore(folder.resume())  # metrics.jsonl cut back to the checkpoint's step

    def log(rec: dict) -> None:
        if main:
            folder.log(rec)
            if on_log:
                on_log(rec)

    if step == 0 and run.evaluator is not None:
        log({"step": 0, "seconds": 0.0, **run.evaluate()})  # the distance before training
        run.samples(0)
    collection = run.collection
    if config.disc_alpha and collection.alphas is None:
        raise ValueError(f"{data_path}: disc_alpha needs object masks; a {collection.kind} collection has none "
                         "(use --preset chairs-tiny-rgb, or --set disc_alpha=false)")
    coverage_target = run.derived.foreground_fraction if config.coverage_prior > 0 else None
    steps = GanSteps(config, run.G, run.D, run.opt_g, run.opt_d, collection, gen=run.gen, render_gen=run.render_gen,
                     mine=mine, info=info, device=device, coverage_target=coverage_target,
                     local_collection=run.local_collection)
    if not config.adversarial and collection.poses is None:
        raise ValueError(f"{data_path}: --no-adversarial needs posed data (a prepared dataset or 3D Chairs); "
                         f"this is a {collection.kind} collection without camera poses")
    run.loop = loop = TrainingLoop(folder, config, step=step, elapsed=elapsed, desc="train",
                                   show_progress=progress and main, max_steps=max_steps)
    last: dict[str, Any] = {}
    acc: dict[str, float] = {}
    n_acc, t_acc, first_dt = 0, 0.0, 0.0
    shown_kid: float | None = None
    for step in loop:
        s = schedules_at(config, step, run.planned)
        for g in (run.G, run.G_ema):
            set_pe_progress(g, pe_progress_at(config, step, s.progress), s.progress)
        losses = steps.iteration(step, s)
        ema_decay = ema_decay_at(config, (step + 1) * config.batch_size)
        ema_update(run.G_ema, run.G, ema_decay)
        dt = loop.step_done()
        run.plan(first_dt)
        if loop.step == 1:
            first_dt = dt
        t_acc += dt
        n_acc += 1
        stats = logit_stats(losses.d_real.detach(), losses.d_fake.detach())
        values = torch.tensor([float(losses.d_loss.detach()), float(losses.g_loss.detach()), float(losses.r1.detach()),
                               float(stats["d_real"]), float(stats["d_fake"])], dtype=torch.float64)
        values = dd.all_reduce_mean(values.to(device), info).cpu()  # the global batch's means
        for key, val in zip(("d_loss", "g_loss", "r1", "d_real", "d_fake"), values.tolist()):
            acc[key] = acc.get(key, 0.0) + val
        finished = loop.finished
        # an interrupted run checkpoints at once (a scheduler's grace period is short); no final eval
        eval_now = config.eval_every > 0 and (loop.due(config.eval_every) or finished) and not loop.stop_requested
        if loop.due(config.log_every) or eval_now or finished:
            rec = _log_record(run, steps, s, acc, n_acc, t_acc, ema_decay, values)
            is_best = False
            if eval_now and run.evaluator is not None:
                rec.update(run.evaluate())
                is_best = rec["kid"] < run.best_kid
                run.best_kid = min(run.best_kid, rec["kid"])
            log(rec)
            shown_kid = rec.get("kid", shown_kid)  # the latest evaluation's, not "nan" between evaluations
            loop.bar.set_postfix(d=f"{rec['d_loss']:.3f}", g=f"{rec['g_loss']:.3f}",
                                 **({} if shown_kid is None else {"kid": f"{shown_kid:.4f}"}))
            last = rec
            acc, n_acc, t_acc = {}, 0, 0.0
            if eval_now:
                run.checkpoint(is_best)
        if loop.due(config.sample_every) or finished or eval_now:  # a grid beside every evaluation
            run.samples(loop.step)
        if loop.due(config.checkpoint_every) and not eval_now:
            run.checkpoint()
    loop.close()
    run.checkpoint()
    run.samples(loop.step)
    folder.close()
    folder.release()
    if dist_info is None:  # the group this call joined: every rank leaves it together
        dd.shutdown_distributed(info)
    return {**last, "step": loop.step, "seconds": loop.elapsed, "best_kid": run.best_kid, "derived": run.derived.to_dict(),
            "interrupted": loop.stop_requested, "signal": loop.signal_name}


def data_fingerprint(collection) -> dict[str, Any]:
    """What a resumed run checks its data against: the collection's description, its path aside."""
    return {k: v for k, v in collection.describe().items() if k != "source"}
