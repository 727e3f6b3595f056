"""Input encodings of the fields: NeRF's positional encoding and its band rules
(:mod:`~anerf.models.fields.encodings.positional`), the box that the grid encodings share
(:mod:`~anerf.models.fields.encodings.box`) and TensoRF's vector-matrix factors
(:mod:`~anerf.models.fields.encodings.vector_matrix`); the hash grids live with their field."""
