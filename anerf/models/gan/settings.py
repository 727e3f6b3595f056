"""What a generator run derived from its collection: the typed settings saved with the run.

:class:`GanSettings` is written as ``config.json``'s ``derived`` and into every checkpoint
(:meth:`GanSettings.to_dict`), and read back by :meth:`GanSettings.from_dict`, which also loads the
``derived`` of runs saved before a key existed (their value then is the one those runs trained with).
The registry's builders take it; the trainer computes it once
(:func:`anerf.train.adversarial.derive_settings`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from anerf.config.checks import settings_from_saved

__all__ = ["GanSettings"]


@dataclass(frozen=True)
class GanSettings:
    """Values the data decided (unless the config named them)."""

    pose_prior: dict[str, Any]  # {"name": sampler name, "options": its keyword arguments}
    fov_x: float  # horizontal field of view, radians
    aabb: list  # (2, 3) the object box, world units
    background: list | None  # (3,) RGB in [0, 1] behind the object; None: not known (no compositing)
    coord_scale: float  # positions scaled into [-1, 1] for the MLP's encoding
    pos_bands: int  # positional-encoding bands of the MLP field (0: none)
    view_dependent: bool
    pose_bank_size: int = 0  # > 0: training poses drawn from the collection's real poses
    foreground_fraction: float | None = None  # of the real pixels (the coverage prior's target)

    def to_dict(self) -> dict[str, Any]:
        """The dict saved as ``derived`` (the fields in order)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GanSettings:
        """From :meth:`to_dict` output or an earlier release's ``derived`` (``ValueError`` naming
        unknown or missing keys)."""
        return settings_from_saved(cls, d)
