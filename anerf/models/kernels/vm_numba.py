"""numba kernels of :mod:`anerf.models.fields.encodings.vector_matrix` (imported lazily through
:func:`anerf.models.kernels.grid_cpu.kernel_module`: numba is optional).

One scale of the encoding is a plane tensor ``(3, S, S, R)`` indexed ``[p, b, a, r]`` and a line tensor
``(3, S, R)`` indexed ``[p, c, r]``: plane ``p`` spans the box axes ``(a, b) = (x, y), (x, z), (y, z)`` and
its line runs along the remaining axis ``c = z, y, x``. Components are last, so the ``R`` values a texel
holds share cache lines. Feature ``(p, r)`` of a point is ``bilinear(plane p)[r] * linear(line p)[r]``,
written to column ``offset + p * R + r`` of the output, times the scale's coarse-to-fine weight.
Texel ``i`` sits at ``u = i / (S - 1)`` (grid_sample's ``align_corners=True``; ``u`` is clamped to [0, 1]).
"""

import numpy as np
from numba import njit, prange

_A = (0, 0, 1)  # plane p: first axis (texel columns)
_B = (1, 2, 2)  # plane p: second axis (texel rows)
_C = (2, 1, 0)  # line p: its axis


@njit(inline="always")
def _texel(u, s):
    # low texel of the interval holding u in [0, s - 2] and the position inside it; NaN stays in range
    p = min(max(u, np.float32(0.0)), np.float32(1.0)) * np.float32(s - 1)
    c = np.floor(p)
    i = np.int64(c) if c == c else np.int64(0)
    i = min(max(i, 0), s - 2)
    return i, p - np.float32(i)


@njit(inline="always")
def _plane_texels(u, i, p, s):
    # point i on plane p: its low texels (a, b) and line texel c, the 4 bilinear weights, the line's fraction
    one = np.float32(1.0)
    ia, fa = _texel(u[i, _A[p]], s)
    ib, fb = _texel(u[i, _B[p]], s)
    ic, fc = _texel(u[i, _C[p]], s)
    return ia, ib, ic, (one - fa) * (one - fb), fa * (one - fb), (one - fa) * fb, fa * fb, fc


@njit(inline="always")
def _forward_range(u, plane, line, wl, offset, out, start, stop):
    s = plane.shape[1]
    nr = plane.shape[3]
    one = np.float32(1.0)
    for i in range(start, stop):
        for p in range(3):
            ia, ib, ic, w00, w10, w01, w11, fc = _plane_texels(u, i, p, s)
            col = offset + p * nr
            for r in range(nr):
                pv = (w00 * plane[p, ib, ia, r] + w10 * plane[p, ib, ia + 1, r]
                      + w01 * plane[p, ib + 1, ia, r] + w11 * plane[p, ib + 1, ia + 1, r])
                lv = (one - fc) * line[p, ic, r] + fc * line[p, ic + 1, r]
                out[i, col + r] = wl * pv * lv


@njit(inline="always")
def _backward_plane(u, plane, line, wl, offset, g, p, r0, r1, gplane, gline):
    # d loss / d (plane p, line p), components r0 <= r < r1, of one scale; the texel values are read again
    # (cheaper than storing them)
    s = plane.shape[1]
    nr = plane.shape[3]
    one = np.float32(1.0)
    col = offset + p * nr
    for i in range(u.shape[0]):
        ia, ib, ic, w00, w10, w01, w11, fc = _plane_texels(u, i, p, s)
        for r in range(r0, r1):
            gr = wl * g[i, col + r]
            if gr == 0.0:
                continue
            pv = (w00 * plane[p, ib, ia, r] + w10 * plane[p, ib, ia + 1, r]
                  + w01 * plane[p, ib + 1, ia, r] + w11 * plane[p, ib + 1, ia + 1, r])
            lv = (one - fc) * line[p, ic, r] + fc * line[p, ic + 1, r]
            gp = gr * lv
            gl = gr * pv
            gplane[p, ib, ia, r] += w00 * gp
            gplane[p, ib, ia + 1, r] += w10 * gp
            gplane[p, ib + 1, ia, r] += w01 * gp
            gplane[p, ib + 1, ia + 1, r] += w11 * gp
            gline[p, ic, r] += (one - fc) * gl
            gline[p, ic + 1, r] += fc * gl


_CHUNK = 512  # samples per parallel task of the forward


@njit(parallel=True, cache=True, boundscheck=False)
def forward_parallel(u, plane, line, wl, offset, out):
    n = u.shape[0]
    for ch in prange((n + _CHUNK - 1) // _CHUNK):
        _forward_range(u, plane, line, wl, offset, out, ch * _CHUNK, min(n, (ch + 1) * _CHUNK))


@njit(cache=True, boundscheck=False)
def forward_serial(u, plane, line, wl, offset, out):
    _forward_range(u, plane, line, wl, offset, out, 0, u.shape[0])


@njit(parallel=True, cache=True, boundscheck=False)
def backward_parallel(u, plane, line, wl, offset, g, gplane, gline, blocks):
    # one (plane, block of components) per task: they own disjoint gradients; 3 * blocks tasks, so that two
    # threads get equal shares (3 planes alone would leave one thread two of them)
    nr = plane.shape[3]
    for t in prange(3 * blocks):
        p, b = t // blocks, t % blocks
        _backward_plane(u, plane, line, wl, offset, g, p, b * nr // blocks, (b + 1) * nr // blocks, gplane, gline)


@njit(cache=True, boundscheck=False)
def backward_serial(u, plane, line, wl, offset, g, gplane, gline):
    nr = plane.shape[3]
    for p in range(3):
        _backward_plane(u, plane, line, wl, offset, g, p, 0, nr, gplane, gline)
