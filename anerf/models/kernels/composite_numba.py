"""numba kernels of packed alpha compositing (:func:`anerf.models.rendering.packed.composite_packed` imports them lazily
through :func:`anerf.models.kernels.grid_cpu.kernel_module`: numba is optional).

The PyTorch path builds the in-ray exclusive scan of the optical depth out of ``ceil(log2 S)`` rounds of
shifted copies, then scatters weights, colours and depths into the rays with ``index_add``, and autograd
replays all of it backwards: some 60 small tensor ops per batch, 8.6 ms of a 138 ms lego training step on
one thread. These kernels walk each ray's samples once forward and once backward.

Per ray, samples ``i`` in order, ``tau_i = sigma_i delta_i``::

    T_i = exp(-sum_{j<i} tau_j),  w_i = T_i (1 - exp(-tau_i)),
    C = sum_i w_i c_i,  O = sum_i w_i,  D = sum_i w_i t_i

and with the upstream gradients ``gC, gO, gD`` (per ray), ``gw_i, gT_i`` (per sample) and
``v_i = gC . c_i + gO + gD t_i + gw_i``::

    dL/dc_i = w_i gC,   dL/dtau_k = T_{k+1} v_k - sum_{i>k} (w_i v_i + gT_i T_i)

(``dw_k / dtau_k = T_k exp(-tau_k) = T_{k+1}``; ``w_i`` and ``T_i`` of later samples fall with ``tau_k``),
the suffix sum kept in float64 as the prefix sum of the forward pass is.
"""

import math

import numpy as np
from numba import njit


@njit(cache=True, boundscheck=False)
def composite_forward(sigma, rgb, t, deltas, ray, weights, trans, color, opacity, depth_sum, median_index):
    """Forward pass over packed samples grouped by ray (``ray (N,)`` int64, non-decreasing).

    ``sigma, t, deltas (N,)``, ``rgb (N, 3)`` float32. Writes ``weights, trans (N,)``; ``color (R, 3)``,
    ``opacity, depth_sum (R,)`` (zero-initialised by the caller); ``median_index (R,)`` (``N`` for a ray
    without samples): the first sample whose cumulative weight reaches half of the ray's total."""
    n = sigma.shape[0]
    start = 0
    while start < n:
        r = ray[start]
        stop = start
        while stop < n and ray[stop] == r:
            stop += 1
        optical = 0.0  # float64: sum of the optical depths before sample i
        o_acc = 0.0
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        d_acc = 0.0
        for i in range(start, stop):
            tau = np.float64(sigma[i]) * np.float64(deltas[i])
            tr = math.exp(-optical)
            w = tr * -math.expm1(-tau)
            trans[i] = tr
            weights[i] = w
            o_acc += w
            c0 += w * rgb[i, 0]
            c1 += w * rgb[i, 1]
            c2 += w * rgb[i, 2]
            d_acc += w * t[i]
            optical += tau
        opacity[r] = o_acc
        color[r, 0] = c0
        color[r, 1] = c1
        color[r, 2] = c2
        depth_sum[r] = d_acc
        # median on the float32 weights as written, against half of their own sum
        cum = np.float32(0.0)
        for i in range(start, stop):
            cum += weights[i]
        half = np.float32(0.5) * cum
        cum = np.float32(0.0)
        for i in range(start, stop):
            cum += weights[i]
            if cum >= half:
                median_index[r] = i
                break
        start = stop


@njit(cache=True, boundscheck=False)
def composite_backward(sigma, rgb, t, deltas, ray, weights, trans, g_color, g_opacity, g_depth, g_weights, g_trans,
                       d_sigma, d_rgb):
    """Gradients of the forward pass: ``d_sigma (N,)``, ``d_rgb (N, 3)`` from the upstream ``g_color (R, 3)``,
    ``g_opacity, g_depth (R,)`` and ``g_weights, g_trans (N,)`` (zeros where an output was not used)."""
    n = sigma.shape[0]
    stop = n
    while stop > 0:
        r = ray[stop - 1]
        start = stop - 1
        while start > 0 and ray[start - 1] == r:
            start -= 1
        gc0 = g_color[r, 0]
        gc1 = g_color[r, 1]
        gc2 = g_color[r, 2]
        go = g_opacity[r]
        gd = g_depth[r]
        after = 0.0  # float64: sum over the later samples of w_i v_i + gT_i T_i
        for i in range(stop - 1, start - 1, -1):
            w = np.float64(weights[i])
            v = gc0 * rgb[i, 0] + gc1 * rgb[i, 1] + gc2 * rgb[i, 2] + go + gd * t[i] + g_weights[i]
            tau = np.float64(sigma[i]) * np.float64(deltas[i])
            t_next = np.float64(trans[i]) * math.exp(-tau)
            d_tau = t_next * v - after
            d_sigma[i] = d_tau * deltas[i]
            d_rgb[i, 0] = w * gc0
            d_rgb[i, 1] = w * gc1
            d_rgb[i, 2] = w * gc2
            after += w * v + g_trans[i] * trans[i]
        stop = start


@njit(cache=True, boundscheck=False)
def distortion_forward(w, s, dl, ray):
    """Sum over the rays of mip-NeRF 360's distortion ``sum_{i,j} w_i w_j |s_i - s_j| + 1/3 sum_i w_i^2 dl_i``
    (float64), samples grouped by ray and in order of ``s`` inside each: the double sum is
    ``2 sum_i w_i (s_i W_{<i} - S_{<i})`` with the running sums ``W`` of ``w`` and ``S`` of ``w s``."""
    n = w.shape[0]
    total = 0.0
    inter = 0.0
    w_run = 0.0
    ws_run = 0.0
    for i in range(n):
        if i > 0 and ray[i] != ray[i - 1]:
            w_run = 0.0
            ws_run = 0.0
        wi = np.float64(w[i])
        si = np.float64(s[i])
        inter += wi * (si * w_run - ws_run)
        total += wi * wi * np.float64(dl[i]) / 3.0
        w_run += wi
        ws_run += wi * si
    return total + 2.0 * inter


@njit(cache=True, boundscheck=False)
def distortion_backward(w, s, dl, ray, scale, d_w):
    """``d_w (N,)`` = ``scale`` times the gradient of :func:`distortion_forward` in ``w``:
    ``2 sum_j w_j |s_i - s_j| + 2/3 w_i dl_i``, the sum split at ``i`` into the ray's sums before and after it."""
    n = w.shape[0]
    start = 0
    while start < n:
        r = ray[start]
        stop = start
        w_all = 0.0
        ws_all = 0.0
        while stop < n and ray[stop] == r:
            w_all += np.float64(w[stop])
            ws_all += np.float64(w[stop]) * np.float64(s[stop])
            stop += 1
        w_run = 0.0  # sums over the samples before i
        ws_run = 0.0
        for i in range(start, stop):
            wi = np.float64(w[i])
            si = np.float64(s[i])
            w_after = w_all - w_run - wi
            ws_after = ws_all - ws_run - wi * si
            spread = (si * w_run - ws_run) + (ws_after - si * w_after)
            d_w[i] = scale * (2.0 * spread + 2.0 / 3.0 * wi * np.float64(dl[i]))
            w_run += wi
            ws_run += wi * si
        start = stop
