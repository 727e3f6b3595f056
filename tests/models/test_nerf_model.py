"""FitSettings: the typed settings a fit derives, saved as config.json's ``derived`` (round trip, old runs)."""

from __future__ import annotations

import pytest

from anerf.config import fit_preset
from anerf.models.nerf_model import FitSettings

# config.json's "derived" of a grid run today, and of an MLP run of an early release (before the sample
# counts, the occupancy resolution, the loss weights and the grid's encoding choices were derived)
GRID_RUN = {"pos_bands": 6, "view_dependent": False, "coord_scale": 0.6667, "pixel_footprint": 0.01, "step_size": 0.02,
            "num_samples": 48, "num_importance": 0, "occupancy_resolution": 41, "distortion_weight": 0.0,
            "sparsity_weight": 0.001, "grid_resolution": 512, "grid_features": 2, "grid_encoding": "vm",
            "scene_box": [[-0.6, -1.2, -0.3], [0.9, 1.2, 1.5]]}
EARLY_RUN = {"pos_bands": 10, "view_dependent": True, "coord_scale": 0.6667, "step_size": 0.01}


def test_to_dict_gives_back_the_saved_dict_key_for_key_in_order():
    settings = FitSettings.from_dict(GRID_RUN)
    assert list(settings.to_dict().items()) == list(GRID_RUN.items())
    assert settings.grid_encoding == "vm" and settings.ndc_aabb is None


def test_a_run_of_an_earlier_release_resolves_to_its_configs_values():
    cfg = fit_preset("vanilla")
    old = FitSettings.from_dict(EARLY_RUN)
    assert old.num_samples is None and old.distortion_weight == 0.0
    resolved = old.resolved(cfg, unbounded=False)
    assert (resolved.num_samples, resolved.num_importance) == (cfg.num_samples, cfg.num_importance)
    assert resolved.grid_features is None and resolved.grid_encoding is None  # an MLP run has no grid
    grid = fit_preset("grid")
    grid.grid.encoding, grid.grid.features_per_level = "auto", "auto"
    in_ndc = FitSettings.from_dict({**EARLY_RUN, "grid_resolution": 64}).resolved(grid, unbounded=True)
    assert (in_ndc.grid_encoding, in_ndc.grid_features) == ("hash", 4)


def test_unknown_and_missing_keys_are_named():
    with pytest.raises(ValueError, match="grid_colour"):
        FitSettings.from_dict({**GRID_RUN, "grid_colour": 1})
    with pytest.raises(ValueError, match="step_size"):
        FitSettings.from_dict({k: v for k, v in EARLY_RUN.items() if k != "step_size"})
