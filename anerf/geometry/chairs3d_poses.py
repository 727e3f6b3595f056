"""The camera prior of the 3D Chairs renders (Aubry et al., CVPR 2014) as poses and a pose sampler.

31 azimuths ``k * 360 / 31``, ``k = 0..30`` x 2 elevations (20 and 30 deg) at one distance
(:data:`CHAIRS3D_DISTANCE`, the ``r096`` of every file name): 62 views per chair. The camera
centre is ``d * (cos(el) cos(az), cos(el) sin(az), sin(el))`` (world z up, azimuth from +x
towards +y), looking at the origin with +z as image up. :class:`Chairs3DPriorSampler` is
registered as ``make_pose_sampler("chairs3d")`` by :mod:`anerf.geometry` itself, so every caller
of :func:`~anerf.geometry.poses.make_pose_sampler` finds it; the file-name parser lives in
:mod:`anerf.data.parsers.chairs3d`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, Sequence

import torch

from anerf.geometry.look_at import look_at
from anerf.geometry.poses import PoseSampler
from anerf.geometry.spherical import spherical_to_cartesian
from anerf.geometry.random import rand

__all__ = ["CHAIRS3D_DISTANCE", "chairs3d_pose", "Chairs3DCameraPrior", "chairs3d_camera_prior",
           "Chairs3DPriorSampler"]

#: The distance every render's file name carries (``r096``), in file units.
CHAIRS3D_DISTANCE = 96.0


def chairs3d_pose(
    elevation_deg: torch.Tensor | float,
    azimuth_deg: torch.Tensor | float,
    distance: torch.Tensor | float,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Camera-to-world poses ``(..., 4, 4)`` (OpenCV axes) on a sphere, looking at the origin, z up.

    Args:
        elevation_deg, azimuth_deg, distance: broadcastable ``(...)``; azimuth from +x towards +y.
    """
    el = torch.deg2rad(torch.as_tensor(elevation_deg, dtype=torch.float64))
    az = torch.deg2rad(torch.as_tensor(azimuth_deg, dtype=torch.float64))
    d = torch.as_tensor(distance, dtype=torch.float64)
    el, az, d = torch.broadcast_tensors(el, az, d)
    eye = d[..., None] * torch.stack([el.cos() * az.cos(), el.cos() * az.sin(), el.sin()], -1)
    return look_at(eye, up=(0.0, 0.0, 1.0)).to(dtype)


@dataclass(frozen=True)
class Chairs3DCameraPrior:
    """The discrete viewpoint set of the 3D Chairs renders.

    Attributes:
        elevations_deg: elevations in degrees (20, 30).
        n_azimuths: azimuths ``k * 360 / n`` for ``k = 0 .. n - 1`` (31).
        distance: camera distance in scene units.
        azimuth_offset_deg: added to every azimuth.
    """

    elevations_deg: tuple[float, ...] = (20.0, 30.0)
    n_azimuths: int = 31
    distance: float = CHAIRS3D_DISTANCE
    azimuth_offset_deg: float = 0.0

    @property
    def azimuths_deg(self) -> torch.Tensor:
        """``(n_azimuths,)`` float64 azimuths in degrees."""
        return torch.arange(self.n_azimuths, dtype=torch.float64) * (360.0 / self.n_azimuths) + self.azimuth_offset_deg

    def __len__(self) -> int:
        return len(self.elevations_deg) * self.n_azimuths

    def angles(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(elevation_deg (V,), azimuth_deg (V,))`` of all ``V = 62`` views, elevation-major."""
        el = torch.tensor(self.elevations_deg, dtype=torch.float64)
        el, az = torch.meshgrid(el, self.azimuths_deg, indexing="ij")
        return el.reshape(-1), az.reshape(-1)

    def poses(self, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``(V, 4, 4)`` camera-to-world poses of all views."""
        el, az = self.angles()
        return chairs3d_pose(el, az, self.distance, dtype=dtype)

    def snap_azimuth(self, azimuth_deg: torch.Tensor) -> torch.Tensor:
        """The nearest grid azimuth (undoes the file names' truncation to whole degrees)."""
        step = 360.0 / self.n_azimuths
        k = torch.round((azimuth_deg - self.azimuth_offset_deg) / step)
        return k * step + self.azimuth_offset_deg


def chairs3d_camera_prior(distance: float = CHAIRS3D_DISTANCE, azimuth_offset_deg: float = 0.0) -> Chairs3DCameraPrior:
    """The 3D Chairs viewpoint prior: 31 azimuths x elevations {20, 30} deg at one ``distance``."""
    return Chairs3DCameraPrior(distance=float(distance), azimuth_offset_deg=float(azimuth_offset_deg))


class Chairs3DPriorSampler(PoseSampler):
    """Uniform camera poses from the 3D Chairs prior; registered as ``make_pose_sampler("chairs3d")`` by :mod:`anerf.geometry`.

    ``mode="discrete"`` draws one of the ``len(elevations) * n_azimuths`` (62) dataset views
    uniformly -- by default running through random permutations of the views (``replace=False``:
    no repeats while ``n <= 62``, what a prepared dataset wants; each draw is still uniform), or
    i.i.d. with ``replace=True``;
    ``"continuous"`` draws the azimuth uniformly in ``[0, 2 pi)`` and the elevation uniformly
    between the lowest and highest prior elevation (the smooth relaxation a 3D-aware GAN's pose
    prior usually wants).

    Options follow :class:`~anerf.geometry.poses.PoseSampler` (angles in **radians**, JSON values,
    ``describe()`` round-trips). ``radius`` is the camera distance, by default the file names'
    :data:`CHAIRS3D_DISTANCE`; pass scene units (e.g. ``radius=2.5``) for normalised objects.

    Args:
        mode: ``"discrete"`` or ``"continuous"``.
        elevations: prior elevations in radians (20 and 30 degrees).
        n_azimuths: azimuths ``azimuth_offset + 2 pi k / n_azimuths``, ``k = 0 .. n - 1``.
        azimuth_offset: radians added to every azimuth.
        replace: discrete mode only, see above.
        prior: a :class:`Chairs3DCameraPrior` (degrees) overriding ``elevations``, ``n_azimuths``,
            ``azimuth_offset`` and, unless given, ``radius``.
        **common: ``radius``, ``target``, ``up``, ``radius_uniform_volume`` of ``PoseSampler``.
    """

    name = "chairs3d"

    def __init__(self, mode: Literal["discrete", "continuous"] = "discrete",
                 elevations: Sequence[float] = (math.radians(20.0), math.radians(30.0)),
                 n_azimuths: int = 31, azimuth_offset: float = 0.0, replace: bool = False, *,
                 prior: Chairs3DCameraPrior | None = None, **common: Any) -> None:
        if prior is not None:
            elevations = [math.radians(e) for e in prior.elevations_deg]
            n_azimuths = prior.n_azimuths
            azimuth_offset = math.radians(prior.azimuth_offset_deg)
            common.setdefault("radius", prior.distance)
        common.setdefault("radius", CHAIRS3D_DISTANCE)
        super().__init__(**common)
        where = type(self).__name__
        if mode not in ("discrete", "continuous"):
            raise ValueError(f"{where}: option 'mode' must be 'discrete' or 'continuous', got {mode!r}")
        try:
            els = [float(e) for e in elevations]
        except (TypeError, ValueError):
            raise ValueError(f"{where}: option 'elevations' must be a list of angles, got {elevations!r}") from None
        if not els or not all(math.isfinite(e) and abs(e) <= math.pi / 2 for e in els):
            raise ValueError(f"{where}: option 'elevations' must be non-empty angles in [-pi/2, pi/2] "
                             f"(radians), got {elevations!r}")
        if isinstance(n_azimuths, bool) or int(n_azimuths) != n_azimuths or n_azimuths < 1:
            raise ValueError(f"{where}: option 'n_azimuths' must be a positive integer, got {n_azimuths!r}")
        if not isinstance(azimuth_offset, (int, float)) or not math.isfinite(azimuth_offset):
            raise ValueError(f"{where}: option 'azimuth_offset' must be a finite number, got {azimuth_offset!r}")
        self.mode = mode
        self.elevations = tuple(els)
        self.n_azimuths = int(n_azimuths)
        self.azimuth_offset = float(azimuth_offset)
        self.replace = bool(replace)

    @property
    def prior(self) -> Chairs3DCameraPrior:
        """The discrete view set in degrees (distance: the mean of a radius range)."""
        r = self.radius if isinstance(self.radius, float) else sum(self.radius) / 2.0
        return Chairs3DCameraPrior(tuple(math.degrees(e) for e in self.elevations), self.n_azimuths, r,
                                   math.degrees(self.azimuth_offset))

    def grid_angles(self, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
        """``(elevation (V,), azimuth (V,))`` radians of the discrete views, elevation-major."""
        el = torch.tensor(self.elevations, dtype=torch.float64)
        az = torch.arange(self.n_azimuths, dtype=torch.float64) * (2.0 * math.pi / self.n_azimuths)
        el, az = torch.meshgrid(el, az + self.azimuth_offset, indexing="ij")
        return el.reshape(-1).to(dtype), az.reshape(-1).to(dtype)

    def sample_angles(self, n: int, generator: torch.Generator | None = None, *,
                      dtype: torch.dtype = torch.float64,
                      device: torch.device | str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(elevation (n,), azimuth (n,))`` in radians."""
        if device is None:
            device = generator.device if generator is not None else torch.device("cpu")
        if self.mode == "discrete":
            el, az = self.grid_angles(dtype)
            v = el.numel()
            gen_device = generator.device if generator is not None else torch.device("cpu")
            if self.replace:
                idx = torch.randint(v, (n,), generator=generator, device=gen_device)
            else:
                perms = [torch.randperm(v, generator=generator, device=gen_device) for _ in range(-(-n // v))]
                idx = torch.cat(perms)[:n] if perms else torch.zeros(0, dtype=torch.long)
            idx = idx.cpu()
            return el[idx].to(device), az[idx].to(device)
        lo, hi = min(self.elevations), max(self.elevations)
        el = lo + (hi - lo) * rand(n, generator, device, dtype)
        az = self.azimuth_offset + 2.0 * math.pi * rand(n, generator, device, dtype)
        return el, az

    def _offsets(self, n, generator, dtype, device):
        el, az = self.sample_angles(n, generator, dtype=dtype, device=device)
        return self._scaled(spherical_to_cartesian(az, el), generator, dtype, device)

    def _extra_options(self) -> dict[str, Any]:
        return {"mode": self.mode, "elevations": list(self.elevations), "n_azimuths": self.n_azimuths,
                "azimuth_offset": self.azimuth_offset, "replace": self.replace}
