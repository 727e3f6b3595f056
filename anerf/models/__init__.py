"""Models: what turns rays and codes into pixels.

Sub-packages, lowest first (``tests/test_layering.py`` holds the rules):

* :mod:`~anerf.models.kernels` -- numba CPU kernels and their loader (imports nothing of models);
* :mod:`~anerf.models.fields` -- radiance fields ``(x, d; z) -> (sigma, rgb)`` and their encodings;
* :mod:`~anerf.models.rendering` -- samplers, occupancy grids, packed samples, compositing and the volume renderer
  (fields reach it only through ``rgb_sigma_fn`` callbacks);
* :mod:`~anerf.models.nerf_model` -- the model of a supervised fit (fields + rendering);
* :mod:`~anerf.models.gan` -- generators, discriminators, GAN losses and the model registry.
"""
