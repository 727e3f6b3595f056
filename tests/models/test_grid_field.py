"""Grid field (anerf.models.fields.grid_field): exact at vertices, trilinear between them (brute-force
reference), continuous across cells, the instant-NGP hash, gradients only on touched vertices,
the RadianceField call contract, coarse-to-fine, total variation, bf16 decoder."""

from __future__ import annotations

import itertools

import pytest
import torch
import torch.nn.functional as F

from anerf.models.fields.grid_field import GridEncoding, GridField, level_resolutions, spatial_hash

LO, HI = torch.tensor([-1.0, -0.5, 0.0]), torch.tensor([1.0, 1.5, 3.0])  # unequal extents on purpose


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _encoding(dense_res: int = 5, hashed_res: int = 9, log2_t: int = 8, f: int = 3) -> GridEncoding:
    """One dense level (6^3 = 216 <= 256 vertices) and one hashed level (10^3 > 256), random features."""
    enc = GridEncoding(LO, HI, num_levels=2, features_per_level=f, log2_table_size=log2_t,
                       base_resolution=dense_res, finest_resolution=hashed_res, generator=_gen(1))
    assert enc.resolutions == [dense_res, hashed_res] and enc.dense == [True, False]
    with torch.no_grad():
        for table in enc.tables:
            table.copy_(torch.randn(table.shape, generator=_gen(2)))
    return enc


def _vertex_value(enc: GridEncoding, level: int, ijk: torch.Tensor) -> torch.Tensor:
    """Stored features of integer vertices ``(..., 3)`` -> ``(..., F)``, read straight from the table."""
    table = enc.tables[level].detach()
    if enc.dense[level]:
        return table[ijk[..., 2], ijk[..., 1], ijk[..., 0]]
    return table[spatial_hash(ijk, enc.table_size)]


def _reference(enc: GridEncoding, x: torch.Tensor) -> torch.Tensor:
    """Brute-force trilinear interpolation in float64: explicit loop over the 8 corners."""
    u = ((x.double() - LO.double()) / (HI - LO).double()).clamp(0, 1)
    out = []
    for level, res in enumerate(enc.resolutions):
        p = u * res
        base = torch.floor(p).clamp(0, res - 1)
        frac = p - base
        acc = 0
        for cx, cy, cz in itertools.product((0, 1), repeat=3):
            c = torch.tensor([cx, cy, cz])
            w = torch.where(c.bool(), frac, 1 - frac).prod(-1)
            acc = acc + w[:, None] * _vertex_value(enc, level, base.long() + c).double()
        out.append(acc)
    return torch.cat(out, -1)


def test_level_resolutions_are_geometric_and_end_at_the_finest():
    assert level_resolutions(1, 16, 128) == [128]
    res = level_resolutions(4, 16, 128)
    assert res == [16, 32, 64, 128]  # b = 2 exactly: no rounding down of 16 * 2^k
    res = level_resolutions(8, 16, 96)
    assert res[0] == 16 and res[-1] == 96 and all(b > a for a, b in zip(res, res[1:]))
    with pytest.raises(ValueError, match="base_resolution"):
        level_resolutions(3, 64, 32)


def test_spatial_hash_matches_unsigned_32bit_reference():
    g = _gen(3)
    ijk = torch.randint(0, 1 << 20, (500, 3), generator=g)
    for t in (1 << 4, 1 << 19):
        ours = spatial_hash(ijk, t)
        ref = [((int(i) * 1) ^ (int(j) * 2654435761) ^ (int(k) * 805459861)) % (1 << 32) % t for i, j, k in ijk.tolist()]
        assert ours.tolist() == ref
        assert int(ours.min()) >= 0 and int(ours.max()) < t
    with pytest.raises(ValueError, match="power of two"):
        spatial_hash(ijk, 100)


def test_exact_at_vertices_dense_and_hashed():
    enc = _encoding()
    for level, res in enumerate(enc.resolutions):
        ijk = torch.stack(torch.meshgrid(*[torch.arange(res + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
        x = LO + ijk.float() / res * (HI - LO)
        f = enc.features_per_level
        got = enc(x)[:, level * f:(level + 1) * f]
        torch.testing.assert_close(got, _vertex_value(enc, level, ijk), atol=2e-5, rtol=0)


def test_trilinear_between_vertices_matches_brute_force():
    enc = _encoding()
    x = LO + torch.rand(2000, 3, generator=_gen(4)) * (HI - LO)
    torch.testing.assert_close(enc(x).double(), _reference(enc, x), atol=2e-5, rtol=0)
    # leading shape is kept; points outside the box read the border (clamped) value
    assert enc(x.reshape(4, 500, 3)).shape == (4, 500, enc.out_dim)
    outside = torch.tensor([[-5.0, 0.5, 1.0], [0.0, 9.0, 1.0]])
    clamped = torch.maximum(torch.minimum(outside, HI), LO)
    torch.testing.assert_close(enc(outside), enc(clamped))


def test_continuous_across_cell_faces():
    enc = _encoding()
    g = _gen(5)
    for level, res in enumerate(enc.resolutions):
        u = torch.rand(300, 3, generator=g)
        face = torch.randint(1, res, (300,), generator=g).float() / res  # an inner cell face along x
        eps = 1e-4
        lo_side = u.clone()
        lo_side[:, 0] = face - eps
        hi_side = u.clone()
        hi_side[:, 0] = face + eps
        with torch.no_grad():
            a = enc(LO + lo_side * (HI - LO))
            b = enc(LO + hi_side * (HI - LO))
        # Lipschitz: |jump| <= (2 eps res) * max |vertex difference| <= 2 eps res * 2 max |v|
        bound = 2 * eps * res * 2 * max(float(t.detach().abs().max()) for t in enc.tables) + 1e-5
        assert float((a - b).abs().max()) <= bound
        # but the slope differs between cells (piecewise, not a global polynomial): not identically zero jump
        assert float((a - b).abs().max()) > 0


def test_gradients_reach_only_the_vertices_of_touched_cells():
    enc = _encoding()
    g = _gen(6)
    u = torch.rand(7, 3, generator=g) * 0.98 + 0.01  # strictly inside cells, no vertex exactly hit
    x = LO + u * (HI - LO)
    enc(x).sum().backward()
    for level, res in enumerate(enc.resolutions):
        base = torch.floor(u * res).long()
        corners = torch.tensor(list(itertools.product((0, 1), repeat=3)))
        touched = (base[:, None, :] + corners).reshape(-1, 3)  # (7 * 8, 3)
        grad = enc.tables[level].grad
        if enc.dense[level]:
            expected = torch.zeros(res + 1, res + 1, res + 1, dtype=torch.bool)
            expected[touched[:, 2], touched[:, 1], touched[:, 0]] = True
            nonzero = (grad != 0).any(-1)
        else:
            expected = torch.zeros(enc.table_size, dtype=torch.bool)
            expected[spatial_hash(touched, enc.table_size)] = True
            nonzero = (grad != 0).any(-1)
        assert torch.equal(nonzero, expected)


def _field(**kw) -> GridField:
    torch.manual_seed(0)
    base = dict(aabb_min=LO, aabb_max=HI, num_levels=3, features_per_level=2, log2_table_size=10,
                base_resolution=4, finest_resolution=16, hidden_width=16, geo_feat_dim=7, color_width=16)
    return GridField(**{**base, **kw}, generator=_gen(7))


@pytest.mark.parametrize("shape_dim,appearance_dim,view_dependent", [(0, 0, False), (4, 3, True), (0, 5, False)])
def test_field_contract_shapes_ranges_and_latent_split(shape_dim, appearance_dim, view_dependent):
    field = _field(shape_dim=shape_dim, appearance_dim=appearance_dim, view_dependent=view_dependent)
    x = LO + torch.rand(2, 5, 6, 3, generator=_gen(8)) * (HI - LO)
    d = F.normalize(torch.randn(2, 5, 1, 3, generator=_gen(9)), dim=-1)  # one direction per ray, broadcast
    zs = torch.randn(2, 1, 1, shape_dim) if shape_dim else None
    za = torch.randn(2, 1, 1, appearance_dim) if appearance_dim else None
    sigma, rgb = field(x, d if view_dependent else None, z_shape=zs, z_app=za)
    assert sigma.shape == (2, 5, 6) and rgb.shape == (2, 5, 6, 3)
    assert sigma.dtype == rgb.dtype == torch.float32
    assert bool((sigma >= 0).all()) and bool(((rgb >= 0) & (rgb <= 1)).all())
    torch.testing.assert_close(field.density(x, z_shape=zs), sigma)
    if appearance_dim:  # z_app changes colour, never density (bit for bit)
        sigma2, rgb2 = field(x, d if view_dependent else None, z_shape=zs, z_app=za + 1)
        assert torch.equal(sigma2, sigma) and not torch.allclose(rgb2, rgb)
    if view_dependent:
        sigma3, _ = field(x, -d, z_shape=zs, z_app=za)
        assert torch.equal(sigma3, sigma)


def test_field_rejects_bad_inputs():
    field = _field(appearance_dim=2)
    x = torch.zeros(4, 3)
    with pytest.raises(ValueError, match="x must have shape"):
        field(torch.zeros(4, 2), z_app=torch.zeros(4, 2))
    with pytest.raises(ValueError, match="pass z_app"):
        field(x)
    with pytest.raises(ValueError, match="z_shape given"):
        field(x, z_shape=torch.zeros(4, 1), z_app=torch.zeros(4, 2))
    with pytest.raises(ValueError, match="does not broadcast"):
        field(x, z_app=torch.zeros(3, 2))
    with pytest.raises(ValueError, match="needs directions"):
        _field(view_dependent=True)(x)
    with pytest.raises(ValueError, match="aabb_max"):
        GridField(aabb_min=(0, 0, 0), aabb_max=(1, 0, 1))


def test_initial_density_is_the_bias_level_everywhere():
    # features ~1e-4: sigma ~ trunc_exp(-1 + decoder(0)); nearly constant over the box
    field = _field()
    with torch.no_grad():
        sigma = field.density(LO + torch.rand(1000, 3, generator=_gen(10)) * (HI - LO))
    assert float(sigma.std() / sigma.mean()) < 1e-2
    assert 0.05 < float(sigma.mean()) < 3.0


def test_coarse_to_fine_levels_and_progress_in_state_dict():
    field = _field(num_levels=4, start_levels=2)
    enc = field.encoding
    x = LO + torch.rand(50, 3, generator=_gen(11)) * (HI - LO)
    full = enc(x).detach()
    field.set_progress(0.0)
    assert enc.level_weights() == [1.0, 1.0, 0.0, 0.0]
    out = enc(x)
    torch.testing.assert_close(out[:, :4], full[:, :4])
    assert bool((out[:, 4:] == 0).all())
    field.set_progress(0.25)  # active = 2 + 0.25 * 2 = 2.5: level 2 at half weight
    assert enc.level_weights() == [1.0, 1.0, 0.5, 0.0]
    torch.testing.assert_close(enc(x)[:, 4:6], 0.5 * full[:, 4:6])
    other = _field(num_levels=4, start_levels=2)
    other.load_state_dict(field.state_dict())  # progress is a buffer: restored with the weights
    assert other.encoding.level_weights() == [1.0, 1.0, 0.5, 0.0]
    with pytest.raises(ValueError, match="NaN"):
        field.set_progress(float("nan"))


def test_total_variation_closed_form():
    enc = GridEncoding(LO, HI, num_levels=1, features_per_level=2, log2_table_size=12,
                       base_resolution=8, finest_resolution=8)
    res = enc.resolutions[0]
    i = torch.arange(res + 1, dtype=torch.float32)
    with torch.no_grad():
        enc.tables[0].copy_((0.3 * i)[None, None, :, None].expand(res + 1, res + 1, res + 1, 2))  # v = 0.3 i
    # neighbours differ by 0.3 along x only: TV = 0.3^2 for every sampled vertex
    tv = enc.total_variation(500, generator=_gen(12))
    torch.testing.assert_close(tv, torch.tensor(0.09))
    with torch.no_grad():
        enc.tables[0].fill_(2.0)
    assert float(enc.total_variation(100, generator=_gen(12))) == 0.0


def test_bf16_decoder_close_to_fp32():
    a = _field()
    b = _field(decoder_precision="bf16")
    b.load_state_dict(a.state_dict())
    x = LO + torch.rand(256, 3, generator=_gen(13)) * (HI - LO)
    sa, ca = a(x)
    sb, cb = b(x)
    assert sb.dtype == cb.dtype == torch.float32
    torch.testing.assert_close(sb, sa, rtol=3e-2, atol=1e-3)
    torch.testing.assert_close(cb, ca, rtol=0, atol=1e-2)


def test_fits_a_smooth_colour_quickly():
    # the grid learns a target colour field by direct regression: error drops 5x in 60 Adam steps
    field = _field()
    x = LO + torch.rand(1024, 3, generator=_gen(14)) * (HI - LO)
    target = torch.sigmoid(torch.sin(3 * x))
    opt = torch.optim.Adam([{"params": field.grid_parameters(), "lr": 5e-2},
                            {"params": field.decoder_parameters(), "lr": 1e-2}])
    first = None
    for _ in range(60):
        loss = ((field(x)[1] - target) ** 2).mean()
        first = float(loss) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < first / 5


def test_loaded_field_mid_coarse_to_fine_gives_the_same_outputs():
    """The direction encoding's BARF window follows the grid's saved progress after load_state_dict
    (before the fix a reloaded view-dependent field used every direction band at once)."""
    kw = dict(num_levels=4, base_resolution=4, finest_resolution=16, log2_table_size=10, view_dependent=True,
              dir_bands=4, start_levels=2, init_scale=0.5)
    torch.manual_seed(0)
    a = GridField(**kw, generator=torch.Generator().manual_seed(0))
    a.set_progress(0.1)
    torch.manual_seed(1)
    b = GridField(**kw, generator=torch.Generator().manual_seed(1))
    b.load_state_dict(a.state_dict())
    x = torch.rand(64, 3) * 2 - 1
    d = torch.nn.functional.normalize(torch.randn(64, 3), dim=-1)
    with torch.no_grad():
        for out_a, out_b in zip(a(x, d), b(x, d)):
            torch.testing.assert_close(out_b, out_a, rtol=0, atol=0)
