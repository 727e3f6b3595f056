"""Radiance fields ``F(x, d; z_shape, z_app) -> (sigma, rgb)``: the NeRF / GRAF MLP
(:mod:`~anerf.models.fields.mlp_field`) and the feature-grid field (:mod:`~anerf.models.fields.grid_field`),
with their encodings in :mod:`~anerf.models.fields.encodings`. Fields know nothing of rays or rendering."""
