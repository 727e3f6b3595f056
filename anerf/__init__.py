"""anerf: 3D-aware image synthesis with adversarial neural radiance fields."""

__version__ = "0.1.0"
