"""Fused CPU kernels (numba) for the multi-resolution grid lookup of :class:`~anerf.models.fields.grid_field.GridEncoding`.

The PyTorch path builds the encoding out of tensor ops: per level an ``(N, 8)`` index tensor, an
``(N, 8)`` weight tensor, a gather and a weighted sum, and autograd's backward adds one scatter
per level. On a CPU those intermediates cost more than the arithmetic. These kernels compute each
sample's cell, weights and rows in registers and touch only the tables: on one lego training batch
(~36k samples, 8 levels) forward + backward is 1.9x faster on one thread and 2.0x on two, a
whole training step 1.3-1.4x (``bench/results/grid_backend.md``). Same layout, hash and
trilinear weights as the module docstring of :mod:`anerf.models.fields.grid_field`; the tests compare
both paths.

* forward: parallel over chunks of samples (samples of one ray are neighbours in memory, so
  their cells share cache lines); every level of a chunk in turn;
* backward: parallel over levels (levels own disjoint tables, so no two threads add into the
  same row), hashed levels first, one level at a time per thread (``chunksize`` 1): a hashed
  level costs ~3x a dense one (cache misses), and static halves of 8 levels would idle a core;
* with one thread, serial kernels on the calling thread (numba's pool would run the work on a
  worker while the caller spins, taking a second core from a neighbouring job);
* ``sparse_grad``: the gradient as sparse COO rows (8 per sample and level) instead of dense tables,
  for a few points looked up beside a large batch (the sparsity term): autograd adds them into the
  batch's dense gradient in place, where a dense one would cost a zeroed and an added copy of every
  table (lego: 3.7 ms of a 110 ms step).

Only what training needs: gradients reach the tables, not the positions (``x.requires_grad``
takes the PyTorch path). numba is optional: without it, on CUDA, or with
``ANERF_GRID_BACKEND=torch``, the PyTorch path runs.
"""

from __future__ import annotations

import importlib
import os
import threading
import warnings

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

__all__ = ["KERNEL_LOCK", "attach_tables", "available", "grid_lookup", "kernel_module", "kernel_threads"]

KERNEL_LOCK = threading.Lock()  # numba's default (workqueue) thread pool is not re-entrant across threads
_kernels = None
_modules: dict[str, object] = {}


def kernel_module(name: str):
    """The numba kernel module ``anerf.models.kernels.<name>``, imported once, or ``None`` when the kernels cannot
    run: numba is missing, it cannot build them (e.g. no writable cache; a RuntimeWarning says so), or
    ``ANERF_GRID_BACKEND=torch``. Shared by the grid lookups and the packed march."""
    if os.environ.get("ANERF_GRID_BACKEND", "auto").lower() == "torch":
        return None
    if name not in _modules:
        try:
            _modules[name] = importlib.import_module(f"anerf.models.kernels.{name}")
        except ImportError:  # numba is optional
            _modules[name] = None
        except Exception as err:  # e.g. no writable cache directory: fall back, but say so
            warnings.warn(f"anerf.models.kernels.{name}: numba kernels unavailable ({err}); using the PyTorch path",
                          RuntimeWarning, stacklevel=2)
            _modules[name] = None
    return _modules[name]


def _load():
    global _kernels
    if _kernels is None:
        module = kernel_module("grid_numba")
        if module is None:
            return False  # decided again next time (the environment variable may change)
        import numba

        _kernels = numba, module
    return _kernels


def available() -> bool:
    """True when the numba kernels can run (numba imports and ``ANERF_GRID_BACKEND`` is not ``torch``)."""
    if os.environ.get("ANERF_GRID_BACKEND", "auto").lower() == "torch":
        return False
    return bool(_load())


def _rows(tables: tuple[Tensor, ...]) -> tuple[np.ndarray, ...]:
    # every level as a (rows, F) array: dense (S, S, S, F) -> (S^3, F), hashed (T, F) as is
    return tuple(t.detach().reshape(-1, t.shape[-1]).numpy() for t in tables)


def kernel_threads() -> int:
    """Threads for the numba kernels, following torch's (``torch.set_num_threads``, torchrun's
    ``OMP_NUM_THREADS``) within numba's pool; sets numba's count to it. Call under :data:`KERNEL_LOCK`."""
    import numba

    threads = max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))
    if threads > 1:
        numba.set_num_threads(threads)
    return threads


def _session():
    numba, kernels = _kernels
    return numba, kernels, kernel_threads()


def _table_grads(u: Tensor, spec, shapes, grad_out: Tensor) -> list[Tensor]:
    # d loss / d tables of the lookups at u (N, 3), given d loss / d features (N, L * F)
    res, dense, level_w, mask = spec
    grads = [torch.zeros(s, dtype=torch.float32) for s in shapes]
    g = grad_out.reshape(u.shape[0], len(grads), -1).float().contiguous()
    order = np.concatenate([np.flatnonzero(~dense), np.flatnonzero(dense)]).astype(np.int64)
    order = order[level_w[order] > 0]  # switched-off levels get no gradient (zeros)
    args = (u.numpy(), _rows(tuple(grads)), res, dense, level_w, mask, g.numpy(), order)
    with KERNEL_LOCK:
        numba, kernels, threads = _session()
        if threads == 1:
            kernels.backward_serial(*args)
        else:
            numba.set_parallel_chunksize(1)  # hand out one level at a time
            try:
                kernels.backward_parallel(*args)
            finally:
                numba.set_parallel_chunksize(0)
    return grads


def _table_grads_sparse(u: Tensor, spec, shapes, grad_out: Tensor) -> list[Tensor | None]:
    # the same gradients as sparse COO tensors (8 N rows per level, duplicates summed when added): for a
    # lookup of a few points beside a large one, whose dense zeros and addition would cost more than its kernel
    res, dense, level_w, mask = spec
    n = u.shape[0]
    g = grad_out.reshape(n, len(shapes), -1).float().contiguous()
    _, kernels, _ = _session()
    grads: list[Tensor | None] = []
    for lvl, shape in enumerate(shapes):
        if level_w[lvl] <= 0:  # switched off: no gradient
            grads.append(None)
            continue
        rows = np.empty(8 * n, dtype=np.int64)
        vals = np.empty((8 * n, g.shape[2]), dtype=np.float32)
        kernels.corner_gradients(u.numpy(), res[lvl], dense[lvl], level_w[lvl], mask, g.numpy(), lvl, rows, vals)
        r = torch.from_numpy(rows)
        if dense[lvl]:  # row (k * S + j) * S + i of a table indexed [k, j, i, f]
            side = shape[0]
            index = torch.stack((r // (side * side), r // side % side, r % side))
        else:
            index = r[None]
        grads.append(torch.sparse_coo_tensor(index, torch.from_numpy(vals), shape, check_invariants=False))
    return grads


class _GridLookup(torch.autograd.Function):
    @staticmethod
    def forward(ctx, u, spec, sparse_grad, *tables):
        res, dense, level_w, mask = spec
        out = torch.empty(u.shape[0], len(tables), tables[0].shape[-1], dtype=torch.float32)
        with KERNEL_LOCK:
            numba, kernels, threads = _session()
            fwd = kernels.forward_parallel if threads > 1 else kernels.forward_serial
            fwd(u.numpy(), _rows(tables), res, dense, level_w, mask, out.numpy())
        ctx.save_for_backward(u)
        ctx.spec, ctx.sparse_grad = spec, sparse_grad
        ctx.shapes = [t.shape for t in tables]
        return out.reshape(u.shape[0], -1)

    @staticmethod
    @once_differentiable  # no double backward through the kernels (an error, not a silent zero)
    def backward(ctx, grad_out):
        (u,) = ctx.saved_tensors
        grads = _table_grads_sparse if ctx.sparse_grad else _table_grads
        return (None, None, None, *grads(u, ctx.spec, ctx.shapes, grad_out))


class _AttachTables(torch.autograd.Function):
    # features looked up earlier (no grad), given back with the tables' gradient of their lookups
    @staticmethod
    def forward(ctx, u, features, spec, *tables):
        ctx.save_for_backward(u)
        ctx.spec = spec
        ctx.shapes = [t.shape for t in tables]
        return features.clone()

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        (u,) = ctx.saved_tensors
        return (None, None, None, *_table_grads(u, ctx.spec, ctx.shapes, grad_out))


def _spec(resolutions, dense, level_weights, table_size):
    return (np.asarray(resolutions, dtype=np.int64), np.asarray(dense, dtype=np.bool_),
            np.asarray(level_weights, dtype=np.float32), int(table_size) - 1)


def grid_lookup(
    u: Tensor, tables: list[Tensor], resolutions: list[int], dense: list[bool], level_weights: list[float],
    table_size: int, sparse_grad: bool = False,
) -> Tensor:
    """Encoding of box coordinates ``u (N, 3)`` in ``[0, 1]`` -> ``(N, L * F)``, float32.

    ``tables[l]``: dense ``(N_l + 1, N_l + 1, N_l + 1, F)`` indexed ``[k, j, i, f]`` or hashed
    ``(T, F)``; all float32, contiguous, on the CPU; gradients flow to the tables only, as dense tensors
    or, with ``sparse_grad``, as sparse COO ones (``8 N`` rows a level).
    """
    return _GridLookup.apply(u.float().contiguous(), _spec(resolutions, dense, level_weights, table_size),
                             bool(sparse_grad), *tables)


def attach_tables(
    u: Tensor, features: Tensor, tables: list[Tensor], resolutions: list[int], dense: list[bool],
    level_weights: list[float], table_size: int,
) -> Tensor:
    """``features (N, L * F)``, looked up at ``u (N, 3)`` by :func:`grid_lookup` without gradients, as a
    tensor whose backward reaches the tables as the lookup's would (the lookup is not repeated)."""
    return _AttachTables.apply(u.float().contiguous(), features.detach(),
                               _spec(resolutions, dense, level_weights, table_size), *tables)
