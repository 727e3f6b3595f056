"""numba kernel of the packed occupancy march (:func:`anerf.models.rendering.packed.march_packed` imports it lazily
through :func:`anerf.models.kernels.grid_cpu.kernel_module`: numba is optional).

The PyTorch path expands every ray's candidate steps into flat tensors (ray ids, steps, ``t``, points,
cell ids, the occupancy gather and the masks: a dozen passes over ~100k candidates per training batch)
before it keeps the few that land in occupied cells. The kernel walks each ray's candidates once and
writes only the kept samples. Its arithmetic is the PyTorch path's, operation for operation in float32
(``t = t0 + (k + u) * step``, ``p = o + t * d``, ``floor((p - lo) / (hi - lo) * res)``), so both keep
exactly the same samples; the tests compare them.
"""

import numpy as np
from numba import njit


@njit(cache=True, boundscheck=False)
def march_kept(o, d, t0, t1, u, k_lo, k_hi, step, lo, hi, res, occupied, out_ray, out_t, out_k):
    """Kept samples of the candidate steps ``k in [k_lo[r], k_hi[r])`` of every ray ``r``, in ray order.

    ``o, d (R, 3)``, ``t0, t1, u (R,)`` float32; ``k_lo, k_hi (R,)`` int64; ``step`` float32; ``lo, hi
    (3,)`` float32 (the occupancy box); ``res`` cells per axis; ``occupied (res**3,)`` bool, flat id
    ``(i * res + j) * res + k``. Writes the kept samples' ray, ``t`` and step into ``out_*`` (sized for
    every candidate) and returns their count."""
    fres = np.float32(res)
    ext0 = hi[0] - lo[0]
    ext1 = hi[1] - lo[1]
    ext2 = hi[2] - lo[2]
    n = 0
    for r in range(o.shape[0]):
        for k in range(k_lo[r], k_hi[r]):
            t = t0[r] + (np.float32(k) + u[r]) * step
            if not t <= t1[r]:
                continue
            p0 = o[r, 0] + t * d[r, 0]
            p1 = o[r, 1] + t * d[r, 1]
            p2 = o[r, 2] + t * d[r, 2]
            # the closed box; a NaN point fails every comparison and stays outside
            if not (lo[0] <= p0 <= hi[0] and lo[1] <= p1 <= hi[1] and lo[2] <= p2 <= hi[2]):
                continue
            i = min(max(np.int64(np.floor((p0 - lo[0]) / ext0 * fres)), 0), res - 1)
            j = min(max(np.int64(np.floor((p1 - lo[1]) / ext1 * fres)), 0), res - 1)
            m = min(max(np.int64(np.floor((p2 - lo[2]) / ext2 * fres)), 0), res - 1)
            if occupied[(i * res + j) * res + m]:
                out_ray[n] = r
                out_t[n] = t
                out_k[n] = k
                n += 1
    return n
