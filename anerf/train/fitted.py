"""A fitted scene after (or during) ``anerf fit``: load a run folder's model, render its views.

Used by the fit loop itself (test renders), by ``anerf render`` / ``anerf eval`` / ``anerf view``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from anerf.data.background import Background
from anerf.data.scene_data import SceneData, load_scene_data
from anerf.geometry import Cameras
from anerf.models.nerf_model import FitSettings, NeRFModel

__all__ = ["FittedRun", "load_fitted_run", "render_views", "scene_of_run"]


@dataclass
class FittedRun:
    """A fit run folder loaded for rendering: its model (eval mode, on the CPU), data and settings."""

    model: NeRFModel
    data: SceneData
    background: Background  # the resolved training background
    config: Any  # FitConfig
    derived: FitSettings
    step: int
    checkpoint: Path


def scene_of_run(data: SceneData, derived: FitSettings) -> SceneData:
    """``data`` in the scene box the run derived (``derived.scene_box``, when there is one)."""
    box = derived.scene_box
    return data if box is None else data.with_box(torch.tensor(box, dtype=torch.float32))


def load_fitted_run(run: str | Path, checkpoint: str = "best", max_test_views: int | None = None) -> FittedRun:
    """The model of ``run/checkpoints/{checkpoint}.pt`` (``latest.pt`` when that one is missing)
    with the data named by ``run/config.json``.

    Raises:
        FileNotFoundError: ``run`` has no ``config.json`` or no checkpoint.
        ValueError: naming ``config.json`` when it is truncated or not a fit's (``DatasetError`` for its data).
    """
    from anerf.config import config_from_dict
    from anerf.train.checkpoints import check_derived_matches, load_intact_checkpoint

    run = Path(run)
    cfg_path = run / "config.json"
    # the one asked for, else the other (missing, or unreadable: a warning names it)
    found = load_intact_checkpoint(run / "checkpoints", (checkpoint, "latest" if checkpoint == "best" else "best"))
    if not cfg_path.is_file() or found is None:
        raise FileNotFoundError(f"{run} has no config.json / checkpoints (run anerf fit first)")
    ckpt, state = found
    try:
        meta = json.loads(cfg_path.read_text())
        config, derived = config_from_dict(meta["config"]), FitSettings.from_dict(meta["derived"])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{cfg_path}: not a readable config.json of anerf fit ({type(exc).__name__}: "
                         f"{str(exc)[:200]})") from None
    check_derived_matches(cfg_path, meta.get("derived"), state)
    data, background = load_scene_data(meta["data"], config.downscale, config.background,
                                       max_test_views=max_test_views, train_views=config.train_views,
                                       alpha_background=config.alpha_background)
    data = scene_of_run(data, derived)
    model = NeRFModel.from_settings(config, derived, data)
    model.load_state_dict(state["model"])
    model.eval()
    return FittedRun(model, data, background, config, derived, int(state["step"]), ckpt)


def render_views(model: NeRFModel, cams: Cameras, data: SceneData, background: Background, chunk: int,
                 supersample: int = 1) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Render full images ``(B, H, W, 3)`` and expected z-depth ``(B, H, W)``, over the evaluation
    background of a run trained on ``background``; also the samples evaluated per ray.

    ``supersample = s``: each pixel is the mean of ``s x s`` rays through the centres of an even grid of
    its sub-pixels (the cameras at ``s`` times the size, averaged back), as a box-downscaled image is
    made; the samples per ray count those rays."""
    s = int(supersample)
    if s < 1:
        raise ValueError(f"supersample must be a whole number >= 1, got {supersample}")
    b, h, w = len(cams), cams.height, cams.width
    o, d, n, f = data.rays(cams.resize(w * s, h * s) if s > 1 else cams)
    bg = background.for_evaluation().color
    with torch.no_grad():
        out = model.render(o, d, n, f, bg, training=False, chunk=chunk)
    rgb = out["rgb"].reshape(b, h, s, w, s, 3).mean(dim=(2, 4)).clamp(0, 1).cpu()
    depth = out["depth"].reshape(b, h, s, w, s).mean(dim=(2, 4)).cpu()
    return rgb, depth, float(out["samples_evaluated"]) / o.shape[0]
