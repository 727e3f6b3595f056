"""Dataclass configs with named presets, saved next to every run so it can be reproduced.

* :mod:`~anerf.config.fit` -- the schema of ``anerf fit`` (:class:`FitConfig` and its sections);
* :mod:`~anerf.config.gan` -- the schema of ``anerf train`` (:class:`GanConfig`; the generators'
  sections, such as :class:`TriplaneConfig`, are declared beside the generators and registered in
  :mod:`anerf.models.gan.registry`);
* :mod:`~anerf.config.fit_presets`, :mod:`~anerf.config.gan_presets` -- the presets, as data;
* :mod:`~anerf.config.checks` -- the checks ``validate()`` is made of;
* :mod:`~anerf.config.loader` -- presets by name, ``config.json`` back to a config, ``--set`` overrides,
  and the old names of models and presets.
"""

from __future__ import annotations

from typing import Any

from anerf.config.fit import FieldConfig, FitConfig, GridConfig, OccupancyConfig
from anerf.config.fit_presets import FIT_PRESETS
from anerf.config.gan import GanConfig, section_class
from anerf.config.gan_presets import GAN_PRESETS, MODEL_PRESETS
from anerf.config.loader import (apply_overrides, canonical_model, config_from_dict, fit_preset, gan_config_from_dict,
                                 gan_preset)

__all__ = ["FieldConfig", "OccupancyConfig", "GridConfig", "FitConfig", "FIT_PRESETS", "fit_preset", "config_from_dict",
           "GanConfig", "TriplaneConfig", "PlatonicConfig", "HologanConfig", "GAN_PRESETS", "MODEL_PRESETS",
           "gan_preset", "gan_config_from_dict", "apply_overrides", "canonical_model"]


def __getattr__(name: str) -> Any:
    """The generators' config sections by class name (``from anerf.config import TriplaneConfig``), read
    from the model registry when first asked for."""
    if name.startswith("_"):  # dunder probes (inspect, pickle, pytest) import nothing
        raise AttributeError(f"module 'anerf.config' has no attribute {name!r}")
    try:
        return section_class(name)
    except AttributeError:
        raise AttributeError(f"module 'anerf.config' has no attribute {name!r}") from None
