"""The named recipes of ``anerf fit`` (``--preset``), as data: the settings each changes from
:class:`~anerf.config.FitConfig`'s defaults (a section lists only the keys it changes). Built by
:func:`anerf.config.fit_preset`; the measurements behind the values are in ``bench/results/``
(``real_scenes/README.md``, ``presets.md``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["FIT_PRESETS"]

FIT_PRESETS: dict[str, dict[str, Any]] = {
    # CPU-friendly: a small field, auto bands, occupancy skipping, no fine pass
    "fast": {
        "field": {"pos_bands": "auto", "dir_bands": 2, "width": 64, "depth": 3, "skips": (), "color_width": 32,
                  "view_dependent": "auto", "density_activation": "trunc_exp"},
        "separate_fine_field": False, "num_samples": 48, "num_importance": 0,
        "occupancy": {"enabled": True, "resolution": 32, "update_every": 16, "warmup_steps": 128},
        "rays_per_batch": 1024, "lr": 5e-3, "adam_eps": 1e-15, "lr_decay_steps": 20_000, "iters": 20_000,
        "eval_every": 500, "eval_views": 8, "log_every": 50, "checkpoint_every": 500, "render_chunk": 8192,
    },
    # NeRF paper / nerf-pytorch: 8 x 256, L = 10 / 4, 64 + 128 samples, 1024 rays, lr 5e-4 (FitConfig's defaults)
    "vanilla": {},
    # Multi-resolution grids and a tiny decoder, marched through an occupancy grid (real_scenes/README.md)
    "grid": {
        # dir bands 2 and trunc_exp density, as instant-NGP; view dependence only where views disagree in colour
        "field": {"kind": "grid", "dir_bands": 2, "view_dependent": "auto", "density_activation": "trunc_exp"},
        "grid": {
            "encoding": "auto",  # TensoRF's vector-matrix factors in a box, the hash grids in NDC
            "c2f_steps": 300, "c2f_start_levels": 4,  # levels switch on over the first 300 steps
            # the sparsity term (drawn where the occupancy prior lets the field be seen) keeps small images from
            # overfitting empty space; the distortion loss empties a forward-facing frustum
            "sparsity_weight": "auto", "sparsity_region": "prior", "distortion_weight": "auto",
            "features_per_level": "auto",  # 4 in NDC, 2 in a box
            "hidden_width": 32, "color_width": 32,  # half instant-NGP's width: more steps on a CPU, same curves
        },
        "separate_fine_field": False, "num_samples": 48, "num_importance": 0,
        # 8-footprint cells; the grid starts from (and stays in) the silhouettes' visual hull
        "occupancy": {"enabled": True, "resolution": "auto", "update_every": 8, "warmup_steps": 128, "prior": "hull"},
        "rays_per_batch": 2048,  # amortises the per-step cost of the tables
        # the 10x decay spans 5k steps or the whole run, whichever is longer
        "lr": 5e-3, "adam_eps": 1e-15, "lr_decay": "budget", "lr_decay_steps": 5_000, "iters": 20_000,
        "eval_every": 500, "eval_views": 8, "log_every": 50, "checkpoint_every": 500, "render_chunk": 8192,
    },
}
