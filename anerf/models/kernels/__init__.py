"""numba CPU kernels (grid and vector-matrix lookups, occupancy marching, packed compositing) and
:mod:`~anerf.models.kernels.grid_cpu`, which loads them lazily (numba is optional) and wraps the grid lookup
as autograd functions. Leaf of :mod:`anerf.models`: imports nothing else of it."""
