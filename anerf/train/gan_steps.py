"""One iteration of adversarial training as phases: a D step, G steps, or the reconstruction ablation.

The paper's Algorithm 1 (GRAF's loop): :meth:`GanSteps.discriminator_phase` scores ``B`` real patches
(random images, random patch scale / shift) against ``B`` fakes rendered without gradients into ``G``,
``L_D = softplus(-D(real)) + softplus(D(fake))`` plus the R1 penalty every ``r1_every`` steps (its weight
times ``r1_every``); :meth:`GanSteps.generator_phase` renders new latents and poses and takes
``L_G = softplus(-D(G(z, pose)))`` plus the generator's :class:`LossTerm` list (priors whose weights follow
the schedules, the generator's own regulariser, mode seeking). With ``disc_local_scale`` a second, local D
(:class:`~anerf.models.gan.discriminator.TwoScaleDiscriminator`) judges patches of the same fakes at a finer pixel
density against patches of the real images at ``local_resolution``, in both phases, from ``disc_local_start`` of the
run on (before it the local D neither learns nor draws anything), its term in G's loss weighted by the
schedule ``local_weight`` (ramped in over ``disc_local_ramp``), on ``disc_local_fraction`` of the batch, the
opacity prior on those patches too with ``disc_local_opacity_prior``. Every
random draw comes from the trainer's generators (``gen`` for the global batch, ``render_gen`` per rank), in a
fixed order, so a resumed run repeats the losses of an uninterrupted one.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any, Callable

import torch
from torch import Tensor, nn

from anerf.config import GanConfig
from anerf.geometry import patch_grid_for_size, sample_image_patches, sample_patch_grid
from anerf.models.gan.augment import augment_images, parse_augment_policy
from anerf.models.gan.losses import (d_loss_nonsaturating, g_loss_nonsaturating, gaussian_blur, logit_stats,
                                     mode_seeking_loss, opacity_binary_prior, r1_penalty)
from anerf.train import distributed as dd
from anerf.train.divergence import check_step_finite
from anerf.train.gan_schedules import Schedules

__all__ = ["LossTerm", "generator_loss_terms", "StepLosses", "GanSteps"]


@dataclass(frozen=True)
class LossTerm:
    """A term added to G's loss: ``weight(schedules) * value(render, (z_shape, z_app))``.

    ``weight`` ``None``: added as it is (the generator's own regulariser); a term whose weight is not
    positive, or whose value is ``None`` (e.g. an opacity prior for a generator without opacity), is skipped.
    """

    name: str
    weight: Callable[[Schedules], float] | None
    value: Callable[[dict[str, Any], tuple[Tensor, Tensor]], Tensor | None]


def _opacity(out: dict[str, Any]) -> Tensor | None:
    return out.get("opacity")


def generator_loss_terms(config: GanConfig, coverage_target: float | None) -> list[LossTerm]:
    """G's terms beside the adversarial loss, in the order they are added.

    ``coverage_target``: the real images' foreground fraction when the coverage prior is on, else ``None``.
    """
    terms = [LossTerm("opacity_prior", lambda s: s.opacity_prior,
                      lambda out, codes: None if _opacity(out) is None else opacity_binary_prior(out["opacity"]))]
    if coverage_target is not None:
        terms.append(LossTerm("coverage_prior", lambda s: config.coverage_prior,
                              lambda out, codes: None if _opacity(out) is None
                              else (out["opacity"].mean() - coverage_target) ** 2))
    terms.append(LossTerm("generator_regularizer", None, lambda out, codes: out.get("regularizer")))
    if config.mode_seeking > 0:
        def mode_seeking(out, codes):
            shown = out["rgb"] if _opacity(out) is None else torch.cat([out["rgb"], out["opacity"][:, None]], 1)
            return mode_seeking_loss(shown.float(), torch.cat(codes, 1))

        terms.append(LossTerm("mode_seeking", lambda s: config.mode_seeking, mode_seeking))
    return terms


@dataclass
class StepLosses:
    """What one iteration reports (this rank's values; D's are zeros when D did not step)."""

    g_loss: Tensor
    d_loss: Tensor
    r1: Tensor
    d_real: Tensor
    d_fake: Tensor


class GanSteps:
    """The phases of one iteration over models, optimisers and the data, for one rank's slice of the batch
    (``mine``: :func:`anerf.train.distributed.rank_slice` of the global batch)."""

    def __init__(self, config: GanConfig, G: nn.Module, D: nn.Module, opt_g, opt_d, collection, *,
                 gen: torch.Generator, render_gen: torch.Generator, mine: slice, info, device: torch.device,
                 coverage_target: float | None, local_collection=None) -> None:
        self.config, self.G, self.D, self.opt_g, self.opt_d = config, G, D, opt_g, opt_d
        self.collection, self.gen, self.render_gen, self.info, self.device = collection, gen, render_gen, info, device
        # disc_local_scale: D is a TwoScaleDiscriminator, local_collection the images at config.local_resolution
        self.local = config.disc_local_scale > 0
        if self.local and (local_collection is None or not hasattr(D, "local")):
            raise ValueError("disc_local_scale needs a TwoScaleDiscriminator and the images at the local resolution")
        self.local_collection = local_collection
        self.local_stats: dict[str, float] = {}  # the local D's mean probabilities, last step (this rank)
        self.mine = mine
        self.terms = generator_loss_terms(config, coverage_target)
        self.augment = parse_augment_policy(config.disc_augment)
        self.autocast = (torch.autocast(device.type, dtype=torch.bfloat16) if config.precision == "bf16"
                         else contextlib.nullcontext())
        self.fake_opacity: dict[str, float] = {}  # of the last G batch (this rank), for the log
        self.d_gate: dict[str, float] = {}  # D's accuracy and whether it stepped, last step (d_accuracy_gate only)
        self.step = 0  # the iteration under way (named when a loss diverges)

    def local_on(self, s: Schedules) -> bool:
        """Whether the local D takes part in this step: it exists and the run is past ``disc_local_start``."""
        return self.local and s.progress >= self.config.disc_local_start

    # ------------------------------------------------------------------ batches
    def fake_batch(self, s: Schedules):
        """Latents, poses and (patches) the sampling grid of this rank's fakes."""
        config, G, gen, mine = self.config, self.G, self.gen, self.mine
        zs, za = G.sample_latents(config.batch_size, gen)
        poses = G.sample_poses(config.batch_size, gen)
        if config.full_frames:
            return zs[mine], za[mine], poses[mine], None
        grid = sample_patch_grid(config.batch_size, config.patch_size, s.s_min, s.s_max, generator=gen).to(self.device)
        return zs[mine], za[mine], poses[mine], grid[mine]

    def real_batch(self, s: Schedules):
        """This rank's real images (or patches), their poses, indices and patch grid."""
        config, collection, device = self.config, self.collection, self.device
        idx = torch.randint(0, len(collection), (config.batch_size,), generator=self.gen)[self.mine]
        images = collection.batch(idx, alpha=config.disc_alpha).to(device)
        poses = collection.poses[idx].to(device) if collection.poses is not None else None
        if config.full_frames:
            return images, poses, idx, None
        grid = sample_patch_grid(config.batch_size, config.patch_size, s.s_min, s.s_max,
                                 generator=self.gen).to(device)[self.mine]
        return sample_image_patches(images, grid), poses, idx, grid

    def local_count(self, n: int) -> int:
        """How many of this rank's ``n`` objects the local D sees: ``disc_local_fraction`` of them, at least one."""
        return max(1, min(n, round(self.config.disc_local_fraction * n)))

    def local_grid(self) -> Tensor:
        """This rank's local patch grids: ``resolution``-sided patches spanning ``disc_local_scale`` of the
        image at a random shift, in G's normalised image coordinates."""
        c = self.config
        scale = c.disc_local_scale
        return sample_patch_grid(c.batch_size, c.resolution, scale, scale, generator=self.gen).to(self.device)[self.mine]

    def real_local_batch(self, k: int) -> tuple[Tensor, Tensor | None]:
        """``k`` real local patches, cut from the images at ``local_resolution`` where G's grid points, and their
        poses; the draws are the whole batch's whatever ``k`` (only the first ``k`` images are loaded)."""
        c, collection = self.config, self.local_collection
        idx = torch.randint(0, len(collection), (c.batch_size,), generator=self.gen)[self.mine][:k]
        images = collection.batch(idx, alpha=c.disc_alpha).to(self.device)
        poses = collection.poses[idx].to(self.device) if collection.poses is not None else None
        size, local = (c.resolution, c.resolution), (c.local_resolution, c.local_resolution)
        return sample_image_patches(images, patch_grid_for_size(self.local_grid()[:k], size, local)), poses

    def render(self, zs: Tensor, za: Tensor, poses: Tensor, grid: Tensor | None, s: Schedules) -> dict[str, Any]:
        """G's training render of a batch, ``config.train_chunk_images`` images at a time (0: all at once).

        Each image is rendered on its own either way, so the chunks change no loss, only the size of the
        tensors each op works on: on a CPU a whole batch of samples falls out of the caches (32 px, batch 16:
        3x the time of batch 8; bench/results/gan_step_profile.md), a few images at a time stay in them.
        Per-image tensors are concatenated, ``samples_evaluated`` summed, scalars (the generator's
        regulariser, a per-image mean) averaged over the images."""
        per = self.config.train_chunk_images
        b = zs.shape[0]
        if per <= 0 or per >= b:
            return self.G.render(zs, za, poses, grid, raw_noise_std=s.density_noise, generator=self.render_gen)
        parts = [self.G.render(zs[i:i + per], za[i:i + per], poses[i:i + per], None if grid is None else grid[i:i + per],
                               raw_noise_std=s.density_noise, generator=self.render_gen) for i in range(0, b, per)]
        sizes = [min(per, b - i) for i in range(0, b, per)]
        out: dict[str, Any] = {}
        for key, first in parts[0].items():
            values = [p[key] for p in parts]
            if key == "samples_evaluated":
                out[key] = sum(values)
            elif isinstance(first, Tensor) and first.dim() > 0 and first.shape[0] == sizes[0]:
                out[key] = torch.cat(values)
            else:  # a per-image mean over the chunk
                out[key] = sum(v * n for v, n in zip(values, sizes)) / b
        return out

    def d_input(self, out: dict) -> Tensor:
        """What D sees of a render: colour in [-1, 1], plus the opacity as a 4th channel with disc_alpha."""
        rgb = out["rgb"].float()
        if self.config.disc_alpha and "opacity" not in out:
            raise ValueError(f"disc_alpha: the {self.config.model} generator renders no opacity for D's silhouette "
                             "channel (use --set disc_alpha=false, or a preset without it such as chairs-tiny-rgb)")
        if self.config.disc_alpha:
            rgb = torch.cat([rgb, out["opacity"].float()[:, None]], 1)
        return rgb * 2.0 - 1.0

    def d_call(self, x: Tensor, poses, blur: float, local: bool = False) -> Tensor:
        """D's logits of ``x`` (``local``: the local discriminator's, of local patches)."""
        x = gaussian_blur(x, blur)
        if self.augment:  # after the blur: the blur stands for a lower resolution, the augmentation for the data
            x = augment_images(x, self.augment, self.render_gen)
        net = self.D.local if local else self.D
        return net(x, poses) if self.config.d_pose_conditioned else net(x)

    # ------------------------------------------------------------------ phases
    def discriminator_phase(self, step: int, s: Schedules) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """One D step (skipped while D's accuracy exceeds ``d_accuracy_gate``): ``(loss, r1, d_real, d_fake)``."""
        config, D, device = self.config, self.D, self.device
        r1 = torch.zeros((), device=device)
        real, real_poses, _, _ = self.real_batch(s)
        zs, za, poses, grid_fake = self.fake_batch(s)
        with torch.no_grad(), self.autocast:
            fake = self.d_input(self.render(zs, za, poses, grid_fake, s))
        do_r1 = config.r1_weight > 0 and step % max(1, config.r1_every) == 0
        real.requires_grad_(do_r1)
        D.requires_grad_(True)
        d_real = self.d_call(real, real_poses, s.blur_sigma)
        d_fake = self.d_call(fake, poses, s.blur_sigma)
        loss_d = d_loss_nonsaturating(d_real, d_fake)
        if do_r1:
            r1 = r1_penalty(d_real, real)
            loss_d = loss_d + config.r1_weight * max(1, config.r1_every) * r1
        if self.local_on(s):  # the same fakes' local patches against real ones, R1 on those too
            k = self.local_count(zs.shape[0])  # the draws are the whole batch's either way: only the first k are used
            real_l, real_l_poses = self.real_local_batch(k)
            with torch.no_grad(), self.autocast:
                fake_l = self.d_input(self.render(zs[:k], za[:k], poses[:k], self.local_grid()[:k], s))
            real_l.requires_grad_(do_r1)
            d_real_l = self.d_call(real_l, real_l_poses, s.blur_sigma, local=True)
            d_fake_l = self.d_call(fake_l, poses[:k], s.blur_sigma, local=True)
            loss_d = loss_d + d_loss_nonsaturating(d_real_l, d_fake_l)
            if do_r1:
                r1_l = r1_penalty(d_real_l, real_l)
                loss_d = loss_d + config.r1_weight * max(1, config.r1_every) * r1_l
                r1 = r1 + r1_l
            stats = logit_stats(d_real_l.detach(), d_fake_l.detach())
            self.local_stats.update(d_local_real=float(stats["d_real"]), d_local_fake=float(stats["d_fake"]))
        update_d = True
        if config.d_accuracy_gate is not None:  # Platonic GAN: D learns only while it is not winning
            accuracy = torch.tensor([logit_stats(d_real.detach(), d_fake.detach())["accuracy"]],
                                    dtype=torch.float64, device=device)
            accuracy = float(dd.all_reduce_mean(accuracy, self.info).item())  # one decision for every rank
            update_d = accuracy <= config.d_accuracy_gate
            self.d_gate.update(d_accuracy=accuracy, d_updated=float(update_d))
        if update_d:
            self.opt_d.zero_grad(set_to_none=True)
            loss_d.backward()
            dd.average_gradients(D, self.info)
            check_step_finite(loss_d, D.parameters(), self.info, step=step, what="D loss", settings="lr_d / lr_g")
            self.opt_d.step()
        return loss_d, r1, d_real, d_fake

    def generator_phase(self, s: Schedules) -> Tensor:
        """One G step against the frozen D; returns G's loss."""
        G = self.G
        zs, za, poses, grid_fake = self.fake_batch(s)
        self.D.requires_grad_(False)
        with self.autocast:
            out = self.render(zs, za, poses, grid_fake, s)
        loss_g = g_loss_nonsaturating(self.d_call(self.d_input(out), poses, s.blur_sigma))
        if s.local_weight > 0:  # the same objects seen up close (0 without a local D or before its start)
            k = self.local_count(zs.shape[0])
            with self.autocast:
                out_l = self.render(zs[:k], za[:k], poses[:k], self.local_grid()[:k], s)
            loss_g = loss_g + s.local_weight * g_loss_nonsaturating(
                self.d_call(self.d_input(out_l), poses[:k], s.blur_sigma, local=True))
            local_prior = self.config.disc_local_opacity_prior * s.opacity_prior
            if local_prior > 0 and out_l.get("opacity") is not None:  # the frames' prior, at the local density
                loss_g = loss_g + local_prior * opacity_binary_prior(out_l["opacity"])
        opacity = out.get("opacity")
        if opacity is not None:
            o = opacity.detach()
            self.fake_opacity["mean"] = float(o.mean())
            self.fake_opacity["semi"] = float(((o > 0.05) & (o < 0.95)).float().mean())
        codes = (zs, za)
        for term in self.terms:
            weight = None if term.weight is None else term.weight(s)
            if weight is not None and not weight > 0:
                continue
            value = term.value(out, codes)
            if value is not None:
                loss_g = loss_g + (value if weight is None else weight * value)
        self.opt_g.zero_grad(set_to_none=True)
        loss_g.backward()
        dd.average_gradients(G, self.info)
        check_step_finite(loss_g, G.parameters(), self.info, step=self.step, what="G loss", settings="lr_g / lr_d")
        self.opt_g.step()
        return loss_g

    def reconstruction_phase(self, s: Schedules) -> Tensor:
        """Ablation without a discriminator: random codes at real views' poses, MSE to those views."""
        real, _, idx, grid = self.real_batch(s)
        zs, za, _, _ = self.fake_batch(s)
        with self.autocast:
            fake = self.G(zs, za, self.collection.poses[idx].to(self.device), grid, raw_noise_std=s.density_noise,
                          generator=self.render_gen).float()
        loss = torch.mean((fake - real) ** 2)
        self.opt_g.zero_grad(set_to_none=True)
        loss.backward()
        dd.average_gradients(self.G, self.info)
        check_step_finite(loss, self.G.parameters(), self.info, step=self.step, what="reconstruction loss",
                          settings="lr_g")
        self.opt_g.step()
        return loss

    def iteration(self, step: int, s: Schedules) -> StepLosses:
        """The phases of one iteration: D then ``g_steps`` G steps, or the reconstruction ablation."""
        self.step = step
        if not self.config.adversarial:
            zero, zeros = torch.zeros((), device=self.device), torch.zeros(1, device=self.device)
            return StepLosses(self.reconstruction_phase(s), zero, zero, zeros, zeros)
        loss_d, r1, d_real, d_fake = self.discriminator_phase(step, s)
        loss_g = self.generator_phase(s)
        for _ in range(max(1, self.config.g_steps) - 1):  # HoloGAN: more G steps per D step
            loss_g = self.generator_phase(s)
        return StepLosses(loss_g, loss_d, r1, d_real, d_fake)
