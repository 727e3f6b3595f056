"""A run folder of ``anerf train`` rebuilt for sampling and evaluation: its config, the models
(:mod:`anerf.models.gan.registry`) and a checkpoint's weights, with the schedules inside the generator
set to the checkpoint's step. Used by ``anerf sample`` / ``anerf eval`` / ``anerf demo`` / ``anerf view``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from anerf.config import GanConfig, gan_config_from_dict
from anerf.models.gan import registry
from anerf.models.gan.generator import copy_for_ema
from anerf.models.gan.settings import GanSettings
from anerf.train.gan_schedules import pe_progress_at, set_pe_progress
from anerf.train.checkpoints import check_derived_matches, load_intact_checkpoint

__all__ = ["GanRun", "load_run"]


class GanRun:
    """The models of a run, rebuilt from ``RUN/config.json`` (+ a checkpoint): ``G``, its EMA copy
    ``G_ema`` and ``D``."""

    def __init__(self, config: GanConfig, derived: GanSettings) -> None:
        self.config, self.derived = config, derived
        self.G, self.D = registry.build_models(config, derived)
        self.G_ema = copy_for_ema(self.G)

    def set_output_resolution(self, resolution: int | None) -> int:
        """Render ``G`` and ``G_ema`` at ``resolution`` px (``None``: the trained one); returns the resolution.

        Raises:
            ValueError: naming the model when its image size is fixed (the 2D GAN, HoloGAN).
        """
        if resolution is None or resolution == self.config.resolution:
            return self.config.resolution
        for g in (self.G, self.G_ema):
            if not hasattr(g, "set_output_resolution"):
                raise ValueError(f"the {self.config.model} generator renders {self.config.resolution} px only "
                                 "(a 2D image generator)")
            try:
                g.set_output_resolution(resolution)
            except ValueError as exc:
                raise ValueError(f"the {self.config.model} generator: {exc}") from None
        return resolution


def load_run(run: str | Path, checkpoint: str = "latest") -> tuple[GanRun, dict[str, Any]]:
    """Rebuild a run's models and load ``checkpoints/<checkpoint>.pt``; returns the run and its
    ``config.json`` (with the checkpoint's ``step`` added).

    Raises:
        FileNotFoundError: no ``config.json`` or no such checkpoint.
        ValueError: the folder holds another kind of run (``anerf fit``'s).
    """
    run = Path(run)
    cfg_path = run / "config.json"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{run}: no config.json (not an anerf train run)")
    saved = json.loads(cfg_path.read_text())
    if saved.get("kind") != "gan":
        raise ValueError(f"{cfg_path}: not an adversarial run (field 'kind' is {saved.get('kind')!r})")
    ckpt = run / "checkpoints" / f"{checkpoint}.pt"
    # the one asked for, else the other when it is unreadable (a warning names it)
    found = load_intact_checkpoint(ckpt.parent, (checkpoint, "latest" if checkpoint == "best" else "best")) \
        if ckpt.is_file() else None
    if found is None:
        raise FileNotFoundError(f"{ckpt}: no checkpoint")
    state = found[1]
    check_derived_matches(cfg_path, saved.get("derived"), state)
    config = gan_config_from_dict(saved["config"])
    r = GanRun(config, GanSettings.from_dict(saved["derived"]))
    r.G.load_state_dict(state["G"])
    r.G_ema.load_state_dict(state["G_ema"])
    r.D.load_state_dict(state["D"])
    saved["step"] = state["step"]
    planned = state.get("planned_images")
    progress = state["step"] * config.batch_size / planned if planned else 0.0
    for g in (r.G, r.G_ema):
        set_pe_progress(g, pe_progress_at(config, state["step"], progress), progress)
    return r, saved
