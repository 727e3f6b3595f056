"""Multi-resolution feature grids + a tiny decoder: ``GridField(x, d; z_shape, z_app) -> (sigma, rgb)``.

Encoding (instant-NGP, Mueller et al. 2022, in plain PyTorch)::

    u = (x - aabb_min) / (aabb_max - aabb_min)         in [0, 1]^3 (clamped: the box border)
    level l = 0..L-1: resolution N_l = floor(N_min * b**l), b = (N_max / N_min) ** (1 / (L - 1)),
        vertices at u = (i, j, k) / N_l, i, j, k in 0..N_l; each vertex holds F features;
        the feature of u is the trilinear interpolation of the 8 vertices of its cell
    encoding(x) = [level 0 (F) | level 1 (F) | ... | level L-1 (F)]          (..., L * F)

Storage per level (``GridEncoding.tables[l]``, an ``nn.Parameter``):

* **dense** while the level has no more vertices than the table, ``(N_l + 1)**3 <= T``:
  ``(N_l + 1, N_l + 1, N_l + 1, F)`` indexed ``[k, j, i, f]`` (z, y, x, features last: a vertex's
  F features share a cache line), interpolated by :func:`torch.nn.functional.grid_sample` on the
  channel-first view (``align_corners=True``: vertex ``i`` sits exactly at ``u = i / N_l``).
  Checkpoints of the earlier ``(F, N+1, N+1, N+1)`` layout are transposed on load;
* **hashed** above: ``(T, F)``; vertex ``(i, j, k)`` lives at row
  ``h = (i * 1  XOR  j * 2654435761  XOR  k * 805459861) mod T`` (instant-NGP's spatial hash; ``T``
  a power of two, so ``mod T`` is ``& (T - 1)`` of the wrapped int64 product). Colliding vertices
  share a row; the decoder learns to resolve collisions from the coarser, collision-free levels.

Both storages interpolate with the same trilinear weights ``prod_a (c_a u_a' + (1 - c_a)(1 - u_a'))``
(``u'`` the position inside the cell, ``c`` the corner bits), so the encoding is exact at
vertices and continuous across cells (C0, piecewise trilinear). Gradients reach exactly the
8 vertices of each cell that a sample falls in (rows of those vertices for hashed levels).

Initialisation: features ``U(-init_scale, init_scale)`` (1e-4, as instant-NGP), so the field
starts as its decoder on ~0 features: density ``act(density_bias + decoder(~0))``, about the
same everywhere.

On the CPU the lookup runs as fused numba kernels (:mod:`anerf.models.kernels.grid_cpu`, ~2x faster
forward + backward) unless the positions need gradients; ``ANERF_GRID_BACKEND=torch`` or
``GridEncoding.backend = "torch"`` selects the PyTorch path everywhere.

Coarse-to-fine (:meth:`GridEncoding.set_progress`): at progress ``p`` the first
``start_levels + p * (L - start_levels)`` levels are on (the next one ramping in linearly);
levels that are off give 0 and are not computed at all (an early step is cheaper). ``p`` is a
buffer, so it is saved in checkpoints and a restored field renders as it was trained.

Decoder (kept tiny so the grid does the work)::

    [encoding (L F), z_shape] -> Linear(hidden_width) + ReLU -> Linear(1 + geo_feat_dim) -> raw
        sigma = act(raw[..., 0] + density_bias)          (softplus or trunc_exp, as RadianceField)
    [raw[..., 1:] (geo_feat_dim), gamma(d) (view_dependent only), z_app] -> Linear(color_width)
        + ReLU -> Linear(3) -> sigmoid -> rgb

``z_app`` and ``d`` enter only the colour head, so they cannot change sigma (docs/architecture.md latent
split). ``decoder_precision="bf16"`` runs the two small MLPs under bf16 autocast (AMX on CPU);
the grid lookups and the density activation stay float32, the outputs are float32.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from anerf.geometry.random import randint
from anerf.models.kernels import grid_cpu
from anerf.models.fields.encodings.box import BoxEncoding
from anerf.models.fields.encodings.positional import PositionalEncoding
from anerf.models.fields.mlp_field import SplitLinear, check_broadcast, code_inputs, trunc_exp
from anerf.models.fields.encodings.vector_matrix import VMEncoding

__all__ = ["GridEncoding", "GridField", "HASH_PRIMES", "level_resolutions", "spatial_hash"]

# instant-NGP's primes (the first is 1: x is used as is).
HASH_PRIMES = (1, 2654435761, 805459861)

# Corner bits of a cell, (8, 3): corner c has offsets ((c >> 2) & 1, (c >> 1) & 1, c & 1) along (x, y, z).
_CORNERS = tuple(((c >> 2) & 1, (c >> 1) & 1, c & 1) for c in range(8))


def level_resolutions(num_levels: int, base_resolution: int, finest_resolution: int) -> list[int]:
    """Cells per axis of each level: ``floor(N_min * b**l)``, ``b = (N_max / N_min) ** (1 / (L - 1))``.

    The last level is exactly ``finest_resolution`` (the float rounding of ``b**(L-1)`` is not trusted).
    """
    if num_levels < 1:
        raise ValueError(f"num_levels must be >= 1, got {num_levels}")
    if base_resolution < 1 or finest_resolution < base_resolution:
        raise ValueError(f"need 1 <= base_resolution <= finest_resolution, got {base_resolution}, {finest_resolution}")
    if num_levels == 1:
        return [int(finest_resolution)]
    b = math.exp((math.log(finest_resolution) - math.log(base_resolution)) / (num_levels - 1))
    res = [math.floor(base_resolution * b**level + 1e-6) for level in range(num_levels - 1)]
    return res + [int(finest_resolution)]


def spatial_hash(ijk: Tensor, table_size: int) -> Tensor:
    """Rows of integer vertices: ``(i * 1 ^ j * 2654435761 ^ k * 805459861) & (T - 1)``.

    Args:
        ijk: ``(..., 3)`` int64 vertex coordinates ``>= 0``.
        table_size: ``T``, a power of two.

    Returns:
        ``(...)`` int64 rows in ``[0, T)``. int64 products wrap modulo ``2**64``; their low bits,
        all that ``& (T - 1)`` keeps, are those of the exact product, so the hash is the same on
        every device and matches the unsigned 32-bit arithmetic of instant-NGP for ``T <= 2**32``.
    """
    if table_size < 1 or table_size & (table_size - 1):
        raise ValueError(f"table_size must be a power of two, got {table_size}")
    h = ijk[..., 0] * HASH_PRIMES[0]
    h = torch.bitwise_xor(h, ijk[..., 1] * HASH_PRIMES[1])
    h = torch.bitwise_xor(h, ijk[..., 2] * HASH_PRIMES[2])
    return torch.bitwise_and(h, table_size - 1)


class GridEncoding(BoxEncoding):
    """Multi-resolution trilinear feature grid over a box (layout and hash in the module docstring).

    Args:
        aabb_min, aabb_max: ``(3,)`` box corners (world units).
        num_levels: ``L``.
        features_per_level: ``F``.
        log2_table_size: ``log2 T``, the rows of a hashed level; levels with ``(N + 1)**3 <= T``
            vertices are dense.
        base_resolution, finest_resolution: ``N_min``, ``N_max`` cells per axis.
        init_scale: features start ``U(-init_scale, init_scale)``.
        start_levels: levels on at coarse-to-fine progress 0 (default: all, i.e. no annealing).
        generator: randomness of the initialisation (default: the global RNG).

    Attributes:
        resolutions: ``[N_l]``; dense: ``[bool]`` per level; out_dim: ``L * F``.
    """

    def __init__(
        self,
        aabb_min: Sequence[float] | Tensor = (-1.0, -1.0, -1.0),
        aabb_max: Sequence[float] | Tensor = (1.0, 1.0, 1.0),
        num_levels: int = 8,
        features_per_level: int = 2,
        log2_table_size: int = 19,
        base_resolution: int = 16,
        finest_resolution: int = 128,
        init_scale: float = 1e-4,
        start_levels: int | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if features_per_level < 1:
            raise ValueError(f"features_per_level must be >= 1, got {features_per_level}")
        if not 1 <= log2_table_size <= 30:
            raise ValueError(f"log2_table_size must be in [1, 30], got {log2_table_size}")
        resolutions = level_resolutions(num_levels, base_resolution, finest_resolution)
        super().__init__(aabb_min, aabb_max, len(resolutions), start_levels)
        self.resolutions = resolutions
        self.features_per_level = int(features_per_level)
        self.table_size = 2 ** int(log2_table_size)
        self.out_dim = self.num_levels * self.features_per_level
        self.dense = [(r + 1) ** 3 <= self.table_size for r in self.resolutions]

        tables = []
        f = self.features_per_level
        for r, dense in zip(self.resolutions, self.dense):
            shape = (r + 1, r + 1, r + 1, f) if dense else (self.table_size, f)
            init = torch.rand(shape, generator=generator) if generator is not None else torch.rand(shape)
            tables.append(nn.Parameter((init * 2 - 1) * init_scale))
        self.tables = nn.ParameterList(tables)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # dense levels were (F, S, S, S) before 2026-12-17: transpose such checkpoints to (S, S, S, F)
        f = self.features_per_level
        for lvl, (r, dense) in enumerate(zip(self.resolutions, self.dense)):
            key = f"{prefix}tables.{lvl}"
            value = state_dict.get(key)
            if dense and value is not None and tuple(value.shape) == (f, r + 1, r + 1, r + 1) and f != r + 1:
                state_dict[key] = value.permute(1, 2, 3, 0).contiguous()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def extra_repr(self) -> str:
        kinds = ", ".join(f"{r}{'' if d else 'h'}" for r, d in zip(self.resolutions, self.dense))
        return f"levels=[{kinds}] (h: hashed, T={self.table_size}), F={self.features_per_level}"

    # ------------------------------------------------------------------ lookups
    def _dense_level(self, table: Tensor, u: Tensor) -> Tensor:
        # grid_sample wants (1, F, D, H, W) (a strided view of the (D, H, W, F) table) and a grid
        # (1, N, 1, 1, 3) of (x, y, z) in [-1, 1].
        g = (u * 2 - 1).reshape(1, -1, 1, 1, 3).to(table.dtype)
        out = F.grid_sample(table.permute(3, 0, 1, 2)[None], g, mode="bilinear", padding_mode="border",
                            align_corners=True)
        return out.reshape(table.shape[-1], -1).t()  # (N, F)

    def _hashed_level(self, table: Tensor, u: Tensor, res: int) -> Tensor:
        p = u * res
        cell = torch.floor(p).clamp(0, res - 1)  # u = 1 belongs to the last cell (fraction 1)
        frac = p - cell
        base = cell.long()
        corners = torch.tensor(_CORNERS, device=u.device)  # (8, 3)
        rows = spatial_hash(base[:, None, :] + corners, self.table_size)  # (N, 8)
        # corner c = (cx, cy, cz) weighs prod over axes of (frac if bit else 1 - frac), as an outer product
        wx, wy, wz = (torch.stack((1 - frac[:, a], frac[:, a]), -1) for a in range(3))
        w = (wx[:, :, None, None] * wy[:, None, :, None] * wz[:, None, None, :]).reshape(-1, 8)
        # index_select (backward: one index_add) measured ~2x faster on CPU than embedding / fancy indexing
        vals = table.index_select(0, rows.reshape(-1)).reshape(-1, 8, table.shape[1])
        return (vals * w[..., None].to(table.dtype)).sum(1)  # (N, F)

    def _kernels_apply(self) -> bool:
        return grid_cpu.available()

    def forward(self, x: Tensor, sparse_grad: bool = False) -> Tensor:
        """Encode world points ``x (..., 3)`` -> ``(..., L * F)`` (float32, level-major).

        ``sparse_grad``: the CPU kernels give the tables sparse COO gradients (the PyTorch path dense ones), for
        a lookup of a few points beside a large one in the same loss: the sparsity term's 300 points would
        otherwise cost a zeroed and an added copy of every table (lego: 3.7 ms of a 110 ms step)."""
        if x.shape[-1:] != (3,):
            raise ValueError(f"x must have shape (..., 3), got {tuple(x.shape)}")
        lead = x.shape[:-1]
        u = self.normalize(x.reshape(-1, 3).float())
        n = u.shape[0]
        if self._use_kernels(x):
            out = grid_cpu.grid_lookup(u, list(self.tables), self.resolutions, self.dense, self.level_weights(),
                                       self.table_size, sparse_grad=sparse_grad)
            return out.reshape(*lead, self.out_dim)
        feats = []
        for table, res, dense, w in zip(self.tables, self.resolutions, self.dense, self.level_weights()):
            if w <= 0.0 or n == 0:
                feats.append(u.new_zeros(n, self.features_per_level))
                continue
            level = self._dense_level(table, u) if dense else self._hashed_level(table, u, res)
            feats.append(level if w >= 1.0 else level * w)
        return torch.cat(feats, dim=-1).reshape(*lead, self.out_dim)

    def attach(self, x: Tensor, u: Tensor, features: Tensor) -> Tensor:
        """``features`` of :meth:`lookup_detached` at ``x (N, 3)`` (box coordinates ``u``), differentiable in
        the tables as :meth:`forward` is. The CPU kernels reuse the features (only the backward runs);
        elsewhere the lookup is repeated with gradients."""
        if self._use_kernels(x):
            return grid_cpu.attach_tables(u, features, list(self.tables), self.resolutions, self.dense,
                                          self.level_weights(), self.table_size)
        return self.forward(x)

    # ------------------------------------------------------------------ regularisers
    def total_variation(self, num_vertices: int, generator: torch.Generator | None = None) -> Tensor:
        """Mean squared difference between neighbouring vertices of the dense levels (a random subset).

        Per dense level, ``num_vertices`` random vertices ``(i, j, k)`` in ``[0, N)^3`` (so the
        ``+1`` neighbours exist) and ``sum over axes of (v[+axis] - v)**2`` averaged over vertices
        and features, then over the levels. Sampling keeps the cost independent of the grid size
        (Plenoxels' stochastic TV). Hashed levels have no neighbourhood and are skipped.

        Returns:
            A scalar (0 without dense levels).
        """
        terms = []
        for table, res, dense, w in zip(self.tables, self.resolutions, self.dense, self.level_weights()):
            if not dense or w <= 0.0:
                continue
            device = table.device
            ijk = randint(0, res, (num_vertices, 3), generator, device)
            flat = table.reshape(-1, table.shape[-1])  # (V, F), V index = (k * (N+1) + j) * (N+1) + i
            side = res + 1
            idx = (ijk[:, 2] * side + ijk[:, 1]) * side + ijk[:, 0]
            v = flat[idx]
            tv = sum(((flat[idx + step] - v) ** 2).mean() for step in (1, side, side * side))
            terms.append(tv)
        if not terms:
            return self.aabb_min.new_zeros(())
        return torch.stack(terms).mean()


class GridField(nn.Module):
    """Grid-backed radiance field with :class:`~anerf.models.fields.mlp_field.RadianceField`'s call interface.

    Args:
        aabb_min, aabb_max: scene box (world units); points outside read the border features.
        num_levels, features_per_level, log2_table_size, base_resolution, finest_resolution,
            init_scale, start_levels: the :class:`GridEncoding`.
        hidden_width: width of the density MLP's hidden layer.
        geo_feat_dim: features passed from the density MLP to the colour head.
        color_width: hidden width of the colour head.
        dir_bands: positional-encoding bands of ``d`` (view-dependent only).
        view_dependent: feed ``gamma(d)`` to the colour head; when False ``d`` is ignored (may be None).
        shape_dim, appearance_dim: latent sizes (``z_shape`` -> density MLP, ``z_app`` -> colour head).
        density_activation: ``"softplus"`` or ``"trunc_exp"``.
        density_bias: constant added to the raw density before the activation.
        decoder_precision: ``"fp32"`` or ``"bf16"`` (autocast of the two MLPs only).
        generator: randomness of the grid initialisation (the MLPs use the global RNG, as nn.Linear).
        encoding: ``"hash"`` (:class:`GridEncoding`) or ``"vm"`` (:class:`~anerf.models.fields.encodings.vector_matrix.VMEncoding`:
            ``num_levels`` scales of ``vm_components`` plane-line pairs, factors ``N(0, init_scale^2)``;
            ``features_per_level``, ``log2_table_size`` and ``base_resolution`` unused).
    """

    def __init__(
        self,
        aabb_min: Sequence[float] | Tensor = (-1.0, -1.0, -1.0),
        aabb_max: Sequence[float] | Tensor = (1.0, 1.0, 1.0),
        num_levels: int = 8,
        features_per_level: int = 2,
        log2_table_size: int = 19,
        base_resolution: int = 16,
        finest_resolution: int = 128,
        hidden_width: int = 64,
        geo_feat_dim: int = 15,
        color_width: int = 64,
        dir_bands: int = 4,
        view_dependent: bool = False,
        shape_dim: int = 0,
        appearance_dim: int = 0,
        density_activation: Literal["softplus", "trunc_exp"] = "trunc_exp",
        density_bias: float = -1.0,
        decoder_precision: Literal["fp32", "bf16"] = "fp32",
        init_scale: float = 1e-4,
        start_levels: int | None = None,
        generator: torch.Generator | None = None,
        encoding: Literal["hash", "vm"] = "hash",
        vm_components: int = 16,
    ) -> None:
        super().__init__()
        if encoding not in ("hash", "vm"):
            raise ValueError(f"encoding must be 'hash' or 'vm', got {encoding!r}")
        if hidden_width < 1 or color_width < 1 or geo_feat_dim < 1:
            raise ValueError(f"hidden_width, color_width and geo_feat_dim must be >= 1, got "
                             f"{hidden_width}, {color_width}, {geo_feat_dim}")
        if shape_dim < 0 or appearance_dim < 0:
            raise ValueError(f"latent sizes must be >= 0, got shape_dim={shape_dim}, appearance_dim={appearance_dim}")
        if density_activation not in ("softplus", "trunc_exp"):
            raise ValueError(f"density_activation must be 'softplus' or 'trunc_exp', got {density_activation!r}")
        if decoder_precision not in ("fp32", "bf16"):
            raise ValueError(f"decoder_precision must be 'fp32' or 'bf16', got {decoder_precision!r}")
        if encoding == "vm":  # num_levels scales of vm_components plane-line pairs; init_scale of the factors
            self.encoding = VMEncoding(aabb_min, aabb_max, num_levels, vm_components, finest_resolution,
                                       init_scale, start_levels, generator)
        else:
            self.encoding = GridEncoding(aabb_min, aabb_max, num_levels, features_per_level, log2_table_size,
                                         base_resolution, finest_resolution, init_scale, start_levels, generator)
        self.shape_dim, self.appearance_dim = int(shape_dim), int(appearance_dim)
        self.view_dependent = bool(view_dependent)
        self.density_activation = density_activation
        self.density_bias = float(density_bias)
        self.decoder_precision = decoder_precision
        self.geo_feat_dim = int(geo_feat_dim)

        enc_dims = (self.encoding.out_dim,) + ((self.shape_dim,) if self.shape_dim else ())
        self.density_hidden = SplitLinear(enc_dims, hidden_width)
        self.density_out = nn.Linear(hidden_width, 1 + self.geo_feat_dim)
        self.dir_encoding = PositionalEncoding(3, dir_bands) if self.view_dependent else None
        # geo features first: SplitLinear needs the full leading shape in its first part
        color_dims: tuple[int, ...] = (self.geo_feat_dim,)
        if self.view_dependent:
            color_dims += (self.dir_encoding.out_dim,)
        if self.appearance_dim:
            color_dims += (self.appearance_dim,)
        self.color_hidden = SplitLinear(color_dims, color_width)
        self.color_out = nn.Linear(color_width, 3)
        # the direction encoding's BARF window is a plain attribute: restore it from the grid's saved
        # progress, so a field loaded mid coarse-to-fine renders as it was trained (set_progress sets both)
        self.register_load_state_dict_post_hook(lambda module, _keys: module._sync_dir_progress())

    def extra_repr(self) -> str:
        return (f"shape_dim={self.shape_dim}, appearance_dim={self.appearance_dim}, "
                f"view_dependent={self.view_dependent}, density_activation={self.density_activation!r}, "
                f"density_bias={self.density_bias}, decoder_precision={self.decoder_precision!r}")

    @property
    def finest_cell(self) -> float:
        """Largest edge of a cell of the finest level (world units): the natural marching step."""
        extent = (self.encoding.aabb_max - self.encoding.aabb_min).max()
        return float(extent) / self.encoding.resolutions[-1]

    def _sync_dir_progress(self) -> None:
        if self.dir_encoding is not None:
            self.dir_encoding.set_progress(float(self.encoding.progress))

    def set_progress(self, progress: float) -> None:
        """Coarse-to-fine progress in ``[0, 1]``: grid levels (see :class:`GridEncoding`) and the
        BARF window of the direction encoding."""
        self.encoding.set_progress(progress)
        if self.dir_encoding is not None:
            self.dir_encoding.set_progress(progress)

    def grid_parameters(self) -> list[nn.Parameter]:
        """The feature tables (they usually want a larger learning rate and no weight decay)."""
        return list(self.encoding.tables)

    def decoder_parameters(self) -> list[nn.Parameter]:
        """Every parameter that is not a feature table."""
        grid = {id(p) for p in self.encoding.tables}
        return [p for p in self.parameters() if id(p) not in grid]

    # ------------------------------------------------------------------ internals
    def _autocast(self, x: Tensor):
        return torch.autocast(device_type=x.device.type, dtype=torch.bfloat16,
                              enabled=self.decoder_precision == "bf16")

    def _density_raw(self, x: Tensor, z_shape: Tensor | None, enc: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``sigma (...)`` float32 and the raw decoder output ``(..., 1 + geo_feat_dim)`` (``enc``: the
        encoding of ``x`` when already looked up)."""
        if x.shape[-1:] != (3,):
            raise ValueError(f"x must have shape (..., 3), got {tuple(x.shape)}")
        lead = x.shape[:-1]
        zs = code_inputs("z_shape", z_shape, self.shape_dim, lead)
        enc = self.encoding(x) if enc is None else enc
        with self._autocast(x):
            raw = self.density_out(F.relu(self.density_hidden([enc, *zs])))
        logit = raw[..., 0].float() + self.density_bias  # exp / softplus of a bf16 logit overflows early
        sigma = F.softplus(logit) if self.density_activation == "softplus" else trunc_exp(logit)
        return sigma, raw

    # ------------------------------------------------------------------ public
    def density(self, x: Tensor, z_shape: Tensor | None = None, sparse_grad: bool = False) -> Tensor:
        """Density only: ``x (..., 3)``, ``z_shape (..., shape_dim)`` broadcastable -> ``sigma (...) >= 0``
        (``sparse_grad``: see :meth:`GridEncoding.forward`; the caller densifies what no dense gradient joined)."""
        return self._density_raw(x, z_shape, self.encoding(x, sparse_grad=True) if sparse_grad else None)[0]

    def forward(
        self,
        x: Tensor,
        d: Tensor | None = None,
        z_shape: Tensor | None = None,
        z_app: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Evaluate the field (same contract as :meth:`RadianceField.forward`).

        Args:
            x: ``(..., 3)`` world points.
            d: ``(..., 3)`` unit directions broadcastable to ``x.shape[:-1]``; ignored (may be None)
                unless ``view_dependent``.
            z_shape: ``(..., shape_dim)`` broadcastable to ``x.shape[:-1]``.
            z_app: ``(..., appearance_dim)`` broadcastable to ``x.shape[:-1]``.

        Returns:
            ``sigma (...)`` float32 ``>= 0`` and ``rgb (..., 3)`` float32 in ``[0, 1]``.
        """
        return self._decode(x, d, z_shape, z_app, None)

    def prepass(self, x: Tensor, z_shape: Tensor | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """Densities of ``x (N, 3)`` without gradients, and the lookups :meth:`forward_from_prepass` reuses:
        ``(sigma (N,), cache)``. Lets a renderer find where rays turn opaque before it pays for gradients."""
        u, features = self.encoding.lookup_detached(x)
        with torch.no_grad():
            sigma = self._density_raw(x, z_shape, features)[0]
        return sigma, {"x": x, "u": u, "features": features}

    def forward_from_prepass(self, cache: dict[str, Tensor], keep: Tensor, d: Tensor | None = None,
                             z_shape: Tensor | None = None, z_app: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """:meth:`forward` of the prepass points ``cache["x"][keep]`` (``keep (N,)`` bool), with gradients,
        without looking the grids up again; ``d``, ``z_shape``, ``z_app`` are those of the kept points."""
        x = cache["x"][keep]
        enc = self.encoding.attach(x, cache["u"][keep], cache["features"][keep])
        return self._decode(x, d, z_shape, z_app, enc)

    def _decode(self, x: Tensor, d: Tensor | None, z_shape: Tensor | None, z_app: Tensor | None,
                enc: Tensor | None) -> tuple[Tensor, Tensor]:
        sigma, raw = self._density_raw(x, z_shape, enc)
        lead = x.shape[:-1]
        parts = [raw[..., 1:]]
        if self.view_dependent:
            if d is None:
                raise ValueError("a view-dependent field needs directions d (or build it with view_dependent=False)")
            parts.append(self.dir_encoding(check_broadcast("d", d, 3, lead)))
        parts += code_inputs("z_app", z_app, self.appearance_dim, lead)
        with self._autocast(x):
            h = F.relu(self.color_hidden(parts))
            rgb = torch.sigmoid(self.color_out(h).float())
        return sigma, rgb.float()
