"""numba kernels of :mod:`anerf.models.kernels.grid_cpu` (which imports this module lazily: numba is optional).

Tables arrive as ``(rows, F)`` float32 arrays (a dense level's rows are ``(k * S + j) * S + i``, S =
N + 1; a hashed level's rows are the spatial hash of :func:`anerf.models.fields.grid_field.spatial_hash`).
Each kernel comes twice: ``*_parallel`` (numba's thread pool) and ``*_serial`` (the calling thread
only; with one thread the pool would still hand the work to a worker while the caller spins).
"""

import numpy as np
from numba import njit, prange

_P1, _P2 = 2654435761, 805459861  # grid_field.HASH_PRIMES[1:] (x's prime is 1)


@njit(inline="always")
def _cell(u, r):
    # vertex index of the cell's low corner in [0, r - 1] (u = 1 belongs to the last cell, as
    # in the PyTorch path) and the position inside it; a NaN u stays inside the table
    p = u * np.float32(r)
    c = np.floor(p)
    i = np.int64(c) if c == c else np.int64(0)
    i = min(max(i, 0), r - 1)
    return i, p - np.float32(i)


@njit(inline="always")
def _corner(c, ix, iy, iz, fx, fy, fz, side, dense, mask):
    # corner c = (c & 1, c >> 1 & 1, c >> 2 & 1) of the cell at (ix, iy, iz): trilinear weight and table row
    one = np.float32(1.0)
    bx = c & 1
    by = (c >> 1) & 1
    bz = (c >> 2) & 1
    w = (fx if bx else one - fx) * (fy if by else one - fy) * (fz if bz else one - fz)
    vx = ix + bx
    vy = iy + by
    vz = iz + bz
    if dense:
        return w, (vz * side + vy) * side + vx
    return w, (vx ^ (vy * _P1) ^ (vz * _P2)) & mask


@njit(inline="always")
def _forward_range(u, tables, res, dense, level_w, mask, out, start, stop):
    nf = out.shape[2]
    for lvl in range(out.shape[1]):
        t = tables[lvl]
        r = res[lvl]
        side = r + 1
        d = dense[lvl]
        wl = level_w[lvl]
        if wl == 0.0:  # a level coarse-to-fine has not switched on yet: 0, not looked up
            for i in range(start, stop):
                for f in range(nf):
                    out[i, lvl, f] = 0.0
            continue
        for i in range(start, stop):
            ix, fx = _cell(u[i, 0], r)
            iy, fy = _cell(u[i, 1], r)
            iz, fz = _cell(u[i, 2], r)
            for f in range(nf):
                out[i, lvl, f] = 0.0
            for c in range(8):
                w, row = _corner(c, ix, iy, iz, fx, fy, fz, side, d, mask)
                w *= wl
                for f in range(nf):
                    out[i, lvl, f] += w * t[row, f]


@njit(inline="always")
def _backward_level(u, t, r, d, wl, mask, g, lvl):
    side = r + 1
    for i in range(u.shape[0]):
        ix, fx = _cell(u[i, 0], r)
        iy, fy = _cell(u[i, 1], r)
        iz, fz = _cell(u[i, 2], r)
        for c in range(8):
            w, row = _corner(c, ix, iy, iz, fx, fy, fz, side, d, mask)
            w *= wl
            for f in range(g.shape[2]):
                t[row, f] += w * g[i, lvl, f]


_CHUNK = 512  # samples per parallel task of the forward (neighbouring samples share cache lines)


@njit(parallel=True, cache=True, boundscheck=False)
def forward_parallel(u, tables, res, dense, level_w, mask, out):
    n = u.shape[0]
    for ch in prange((n + _CHUNK - 1) // _CHUNK):
        _forward_range(u, tables, res, dense, level_w, mask, out, ch * _CHUNK, min(n, (ch + 1) * _CHUNK))


@njit(cache=True, boundscheck=False)
def forward_serial(u, tables, res, dense, level_w, mask, out):
    _forward_range(u, tables, res, dense, level_w, mask, out, 0, u.shape[0])


@njit(parallel=True, cache=True, boundscheck=False)
def backward_parallel(u, grads, res, dense, level_w, mask, g, order):
    # one level per task: levels own disjoint tables, so no two threads add into the same row
    for k in prange(order.shape[0]):
        lvl = order[k]
        _backward_level(u, grads[lvl], res[lvl], dense[lvl], level_w[lvl], mask, g, lvl)


@njit(cache=True, boundscheck=False)
def backward_serial(u, grads, res, dense, level_w, mask, g, order):
    for k in range(order.shape[0]):
        lvl = order[k]
        _backward_level(u, grads[lvl], res[lvl], dense[lvl], level_w[lvl], mask, g, lvl)


@njit(cache=True, boundscheck=False)
def corner_gradients(u, r, d, wl, mask, g, lvl, rows, vals):
    """One level's gradient as a list of rows: ``rows (8 N,)`` the table rows of every sample's 8 corners,
    ``vals (8 N, F)`` what each adds there (a sparse gradient, duplicates to be summed)."""
    side = r + 1
    for i in range(u.shape[0]):
        ix, fx = _cell(u[i, 0], r)
        iy, fy = _cell(u[i, 1], r)
        iz, fz = _cell(u[i, 2], r)
        for c in range(8):
            w, row = _corner(c, ix, iy, iz, fx, fy, fz, side, d, mask)
            w *= wl
            k = i * 8 + c
            rows[k] = row
            for f in range(g.shape[2]):
                vals[k, f] = w * g[i, lvl, f]
