"""Generated shapes: each generator's density per identity (:mod:`anerf.eval.field_surfaces`), meshes in the
object box at the generator's level, the reasons for none."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from anerf.models.gan.settings import GanSettings
from anerf.config import gan_preset
from anerf.models.gan import registry
from anerf.eval.field_surfaces import NoDensityError, generator_surface_fields
from anerf.eval.generator_shapes import generated_meshes, generator_shape_metrics, real_shapes


def identity_density(G, zs, za):
    return generator_surface_fields(G, zs, za).density

DERIVED = GanSettings.from_dict({"pose_prior": {"name": "sphere", "options": {"radius": 2.5}}, "fov_x": 0.6,
           "aabb": [[-1.0] * 3, [1.0] * 3], "background": [1.0, 1.0, 1.0], "coord_scale": 1.0, "pos_bands": 2,
           "view_dependent": False})


def _generator(model: str):
    cfg = gan_preset(f"chairs-tiny-{model}" if model in ("mlp", "platonicgan", "hologan") else "chairs-tiny")
    cfg.model = model
    if model == "platonicgan":
        cfg.platonic.base_channels = 16
    registry.model_spec(model).normalize(cfg)
    G, _ = registry.build_models(cfg, DERIVED)
    return G.eval()


def _points(n: int = 500, seed: int = 0) -> torch.Tensor:
    return torch.rand(n, 3, generator=torch.Generator().manual_seed(seed)) * 2.4 - 1.2  # some outside the box


def test_each_identity_has_its_own_density_as_the_generator_renders_it():
    x = _points()
    inside = (x.abs() <= 1.0).all(-1)
    for model in ("mlp", "triplane", "platonicgan"):
        G = _generator(model)
        zs, za = G.sample_latents(2, torch.Generator().manual_seed(1))
        with torch.no_grad():
            sigma = identity_density(G, zs[:1], za[:1])(x)
            other = identity_density(G, zs[1:], za[1:])(x)
            if model == "mlp":
                ref = G.field(x, None, z_shape=zs[:1].expand(len(x), -1), z_app=za[:1].expand(len(x), -1))[0]
            elif model == "triplane":
                ref = G.density(zs[:1], x[None])[0]
            else:  # the voxel grid of both codes, read where the renderer reads it
                from anerf.models.gan.platonicgan import sample_volume

                raw = G.volume(zs[:1], za[:1])
                ref = G.density_color(sample_volume(raw, G.box_coordinates(x)[None])[0].T)[0]
        assert sigma.shape == (500,) and (sigma >= 0).all(), model
        assert torch.allclose(sigma[inside], ref[inside], rtol=1e-4, atol=1e-5), model
        assert torch.equal(sigma[~inside], torch.zeros(int((~inside).sum()))), model  # nothing outside the box
        assert not torch.allclose(sigma, other), model  # another shape code, another shape
        if model != "platonicgan":  # the appearance code never moves density (Platonic GAN's one code does)
            with torch.no_grad():
                assert torch.equal(identity_density(G, zs[:1], za[1:])(x), sigma), model


def test_generators_without_a_density_say_why():
    for model, words in (("gan2d", "no 3D field"), ("hologan", "features, not a density")):
        G = _generator(model)
        with pytest.raises(NoDensityError, match=words):
            identity_density(G, *G.sample_latents(1))
        assert words in generator_shape_metrics(G, None, n=4, resolution=16)["skipped"]


class _Balls(nn.Module):
    """A density field: a solid ball of radius ``0.3 + 0.1 * |z_0|`` (density 200 inside, 0 outside)."""

    shape_dim, appearance_dim = 1, 0

    def density(self, x: torch.Tensor, z_shape: torch.Tensor | None = None) -> torch.Tensor:
        radius = 0.3 + 0.1 * z_shape[..., 0].abs()
        return 200.0 * (x.norm(dim=-1) < radius).float()

    def forward(self, x, d=None, z_shape=None, z_app=None):
        return self.density(x, z_shape), torch.full((*x.shape[:-1], 3), 0.5)


def test_meshes_of_the_identities_lie_in_the_object_box_at_their_size():
    from anerf.geometry import Intrinsics, make_pose_sampler
    from anerf.models.gan.generator import RadianceGenerator
    from anerf.models.rendering.volume_renderer import RenderSettings

    G = RadianceGenerator(_Balls(), Intrinsics.from_fov(0.6, 8, 8), make_pose_sampler("sphere", radius=2.5),
                          torch.tensor([[-1.0] * 3, [1.0] * 3]), RenderSettings(num_samples=32))
    out = generated_meshes(G, n=3, seed=5, resolution=40)
    assert math.isclose(out.level, math.log(2.0) / (2.0 / 32))  # opacity 0.5 over one of the 32 steps
    zs, _ = G.sample_latents(3, torch.Generator().manual_seed(5))  # the identities anerf sample --seed 5 draws
    assert out.identities == [0, 1, 2] and out.empty == [] and out.resolution == 40
    for mesh, z in zip(out.meshes, zs):
        r = np.linalg.norm(mesh.vertices, axis=1)
        assert abs(np.median(r) - (0.3 + 0.1 * abs(float(z[0])))) < 2.0 / 40  # within a cell
        assert mesh.is_watertight
    # a field with nothing above the level: every identity empty, said so
    G.field = type("Empty", (_Balls,), {"density": lambda self, x, z_shape=None: torch.zeros(x.shape[:-1])})()
    assert generated_meshes(G, n=2, resolution=16).empty == [0, 1]


def test_real_shapes_need_a_collection_that_records_meshes(tmp_path):
    class Folder:
        kind, source = "image_folder", tmp_path

    assert real_shapes(Folder()) == "the image_folder collection records no meshes of its objects"
