"""The training-time evaluation of an adversarial run: KID / MMD of a fixed set of EMA samples against a
fixed set of real images, silhouettes against the real masks on posed collections, and a cheap version
of ``anerf eval``'s shape metrics (``eval_shapes`` identities meshed at ``eval_shape_resolution`` cells
against as many real meshes; logged as ``shape_cov`` / ``shape_mmd`` / ``shape_nna``, the real-halves
reference as ``shape_real_*`` and the cost as ``shape_seconds``)."""

from __future__ import annotations

import torch
from torch import nn

from anerf.config import GanConfig

__all__ = ["SampleEvaluator"]

class SampleEvaluator:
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
        # shape metrics: the real meshes' point clouds (and their Chamfer matrix) built at the first evaluation
        self.collection = collection
        self.shape_count, self.shape_resolution = int(config.eval_shapes), int(config.eval_shape_resolution)
        self.shape_seed = config.seed + 4242
        self.real_shapes = None
        self.shape_skipped: str | None = None if self.shape_count > 0 else "eval_shapes is 0"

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
        res.update(self.shapes(G))
        return res

    def shapes(self, G: nn.Module) -> dict[str, float]:
        """``shape_*`` numbers of :func:`anerf.eval.generator_shapes.generator_shape_metrics` (empty when the
        generator has no density or the collection no meshes: ``shape_skipped`` says why)."""
        if self.shape_skipped is not None:
            return {}
        from anerf.eval.generator_shapes import generator_shape_metrics, real_shapes

        if self.real_shapes is None:
            self.real_shapes = real_shapes(self.collection, self.shape_count, self.shape_seed)
        rep = generator_shape_metrics(G, n=self.shape_count, resolution=self.shape_resolution, seed=self.shape_seed,
                                      real=self.real_shapes)
        if "skipped" in rep:
            if "n_empty" not in rep:  # no density, no meshes: the same at every evaluation
                self.shape_skipped = rep["skipped"]
            return {"shape_empty": float(rep.get("n_empty", 0))} if "n_empty" in rep else {}
        keys = ("cov", "mmd", "nna", "real_cov", "real_mmd", "real_nna", "seconds")
        return {**{f"shape_{k}": float(rep[k]) for k in keys}, "shape_empty": float(rep["n_empty"])}
