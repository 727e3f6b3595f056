"""Volume rendering: samplers (rays in, samples out), occupancy grids for empty-space skipping, packed
samples, alpha compositing and :class:`~anerf.models.rendering.volume_renderer.VolumeRenderer`, which evaluates
a field through an ``rgb_sigma_fn`` callback (nerfstudio's sampler / field / renderer split). Never imports
fields or generators."""
