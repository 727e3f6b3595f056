"""Camera-pose samplers, orbit / spiral video paths and the LLFF spiral render path.

Conventions (see shared/DESIGN.md and :mod:`anerf.geometry.conventions`):

* **World**: right-handed, **z up**. Directions are parametrised by
  ``azimuth`` -- the angle in the xy-plane measured from **+x towards +y** (counter-clockwise
  seen from above), ``atan2(y, x)`` -- and ``elevation`` -- the angle above the horizon
  (xy-plane), **positive towards +z**, in ``[-pi/2, pi/2]``. All angles are in radians::

      position = radius * (cos(el) cos(az), cos(el) sin(az), sin(el))

  The GRAF prior's polar angle ``phi`` is measured from +z, so ``elevation = pi/2 - phi`` and
  its ``theta`` is our azimuth.
* **Poses**: camera-to-world ``(N, 4, 4)`` with OpenCV camera axes (x right, y down,
  z forward); every sampled camera looks at its ``target`` through :func:`look_at`, which is
  finite at the poles. The samplers always sample positions in the z-up frame above; ``up``
  only sets the cameras' roll.
* **Randomness**: every sampler draws only from the ``torch.Generator`` it is given
  (``generator=None`` uses torch's global RNG), so a seed fixes the output for a given
  dtype and device. Outputs are on ``device`` (default: the generator's device, else CPU)
  in ``dtype`` (default: torch's default dtype, float32).
* **Radius**: a float, or a pair ``(r_min, r_max)``; a pair is sampled uniformly in
  radius by default, or uniformly in the volume of the spherical shell with
  ``radius_uniform_volume=True`` (``r = (r_min^3 + u (r_max^3 - r_min^3))^(1/3)``).
"""

from __future__ import annotations

import inspect
import math
from typing import Any, ClassVar, Sequence

import torch

from anerf.geometry.look_at import look_at
from .random import rand, randn

__all__ = [
    "spherical_to_cartesian",
    "pose_angles",
    "sample_radius",
    "sample_sphere",
    "sample_hemisphere",
    "sample_ranges",
    "sample_gaussian",
    "sample_graf_prior",
    "poses_looking_at",
    "PoseSampler",
    "SphereSampler",
    "HemisphereSampler",
    "RangeSampler",
    "GaussianSampler",
    "GRAFPriorSampler",
    "register_pose_sampler",
    "make_pose_sampler",
    "available_pose_samplers",
    "unregister_pose_sampler",
    "orbit_poses",
    "spiral_poses",
    "average_pose",
    "optical_axes_focus",
    "llff_spiral_path",
]

Radius = float | Sequence[float]
Vec3 = torch.Tensor | Sequence[float]

_HALF_PI = math.pi / 2.0
_TWO_PI = 2.0 * math.pi
# Slack for user-given angle ranges typed as rounded numbers (e.g. 1.5708 for pi/2).
_ANGLE_SLACK = 1e-6


# ----------------------------------------------------------------------------- validation
def _range(name: str, value: Sequence[float], lo: float | None = None, hi: float | None = None,
           where: str = "") -> tuple[float, float]:
    """Validate a ``(low, high)`` option; ``low == high`` is allowed (a fixed value)."""
    prefix = f"{where}: " if where else ""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{prefix}option {name!r} must be a pair (low, high), got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{prefix}option {name!r} must be finite, got {value!r}")
    if a > b:
        raise ValueError(f"{prefix}option {name!r} is an empty range: low {a} > high {b}")
    if lo is not None and a < lo - _ANGLE_SLACK:
        raise ValueError(f"{prefix}option {name!r} must lie in [{lo:.6g}, {hi:.6g}], got {value!r}")
    if hi is not None and b > hi + _ANGLE_SLACK:
        raise ValueError(f"{prefix}option {name!r} must lie in [{lo:.6g}, {hi:.6g}], got {value!r}")
    if lo is not None:
        a = max(a, lo)
    if hi is not None:
        b = min(b, hi)
    return a, b


def _radius(radius: Radius, where: str = "") -> tuple[float, float]:
    """``(r_min, r_max)`` from a float or a pair; both must be positive."""
    prefix = f"{where}: " if where else ""
    if isinstance(radius, (int, float)) or (isinstance(radius, torch.Tensor) and radius.numel() == 1):
        r = float(radius)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"{prefix}option 'radius' must be positive and finite, got {radius!r}")
        return r, r
    r0, r1 = _range("radius", radius, where=where)
    if r0 <= 0:
        raise ValueError(f"{prefix}option 'radius' must be positive, got {radius!r}")
    return r0, r1


def _azimuth_range(value: Sequence[float], where: str = "") -> tuple[float, float]:
    a0, a1 = _range("azimuth_range", value, where=where)
    if a1 - a0 > _TWO_PI + _ANGLE_SLACK:
        raise ValueError(f"{where + ': ' if where else ''}option 'azimuth_range' spans more than 2 pi "
                         f"({a1 - a0:.6g} rad), which would cover some directions twice")
    return a0, a1


def _elevation_range(value: Sequence[float], where: str = "") -> tuple[float, float]:
    return _range("elevation_range", value, -_HALF_PI, _HALF_PI, where=where)


def _count(n: int) -> int:
    if int(n) != n or n < 0:
        raise ValueError(f"the number of samples n must be a non-negative integer, got {n!r}")
    return int(n)


def _placement(generator: torch.Generator | None, dtype: torch.dtype | None,
               device: torch.device | str | None) -> tuple[torch.dtype, torch.device]:
    dtype = dtype if dtype is not None else torch.get_default_dtype()
    if device is None:
        device = generator.device if generator is not None else torch.device("cpu")
    return dtype, torch.device(device)


def _uniform(n: int, lo: float, hi: float, generator, dtype, device) -> torch.Tensor:
    """``(N,)`` samples of U(lo, hi)."""
    return lo + (hi - lo) * rand(n, generator, device, dtype)


# ----------------------------------------------------------------------------- geometry helpers
def spherical_to_cartesian(azimuth: torch.Tensor, elevation: torch.Tensor,
                           radius: torch.Tensor | float = 1.0) -> torch.Tensor:
    """Points ``radius * (cos el cos az, cos el sin az, sin el)`` (z up).

    Args:
        azimuth, elevation: ``(...)`` radians (azimuth from +x towards +y, elevation above
            the xy-plane).
        radius: ``(...)`` or a float.

    Returns:
        ``(..., 3)``.
    """
    cos_el = torch.cos(elevation)
    xyz = torch.stack([cos_el * torch.cos(azimuth), cos_el * torch.sin(azimuth), torch.sin(elevation)], -1)
    return xyz * torch.as_tensor(radius, dtype=xyz.dtype, device=xyz.device).unsqueeze(-1)


def _band_directions(n: int, z_lo: float, z_hi: float, az_lo: float, az_hi: float,
                     generator, dtype, device) -> torch.Tensor:
    """``(N, 3)`` unit vectors uniform in area on the band ``z in [z_lo, z_hi]``, azimuth in a range.

    Archimedes: the area of a spherical zone is proportional to its height, so z (= sin el)
    uniform gives a uniform density on the sphere.
    """
    z = _uniform(n, z_lo, z_hi, generator, dtype, device)
    az = _uniform(n, az_lo, az_hi, generator, dtype, device)
    rho = torch.sqrt((1.0 - z * z).clamp_min(0.0))
    return torch.stack([rho * torch.cos(az), rho * torch.sin(az), z], -1)


def sample_radius(n: int, radius: Radius = 1.0, *, radius_uniform_volume: bool = False,
                  generator: torch.Generator | None = None, dtype: torch.dtype | None = None,
                  device: torch.device | str | None = None) -> torch.Tensor:
    """``(N,)`` radii: constant for a float; for ``(r_min, r_max)`` uniform in radius, or in shell volume.

    A fixed radius draws no random numbers, so it does not advance ``generator``.
    """
    n = _count(n)
    dtype, device = _placement(generator, dtype, device)
    r0, r1 = _radius(radius)
    if r0 == r1:
        return torch.full((n,), r0, dtype=dtype, device=device)
    u = rand(n, generator, device, dtype)
    if radius_uniform_volume:
        # Inverse CDF of p(r) ~ r^2 on [r0, r1].
        return (r0 ** 3 + u * (r1 ** 3 - r0 ** 3)).pow(1.0 / 3.0)
    return r0 + u * (r1 - r0)


def _scale(directions: torch.Tensor, radius: Radius, radius_uniform_volume: bool,
           generator, dtype, device) -> torch.Tensor:
    r = sample_radius(directions.shape[0], radius, radius_uniform_volume=radius_uniform_volume,
                      generator=generator, dtype=dtype, device=device)
    return directions * r.unsqueeze(-1)


# ----------------------------------------------------------------------------- position samplers
def sample_sphere(n: int, radius: Radius = 1.0, *, radius_uniform_volume: bool = False,
                  generator: torch.Generator | None = None, dtype: torch.dtype | None = None,
                  device: torch.device | str | None = None) -> torch.Tensor:
    """Positions uniform in area on the sphere about the origin (z ~ U(-1, 1), azimuth ~ U(0, 2 pi)).

    Returns:
        ``(N, 3)``; unit vectors when ``radius=1``.
    """
    n = _count(n)
    _radius(radius)
    dtype, device = _placement(generator, dtype, device)
    d = _band_directions(n, -1.0, 1.0, 0.0, _TWO_PI, generator, dtype, device)
    return _scale(d, radius, radius_uniform_volume, generator, dtype, device)


def sample_hemisphere(n: int, radius: Radius = 1.0, *, radius_uniform_volume: bool = False,
                      generator: torch.Generator | None = None, dtype: torch.dtype | None = None,
                      device: torch.device | str | None = None) -> torch.Tensor:
    """Positions uniform in area on the upper (z >= 0) hemisphere: z ~ U(0, 1), azimuth ~ U(0, 2 pi).

    Returns:
        ``(N, 3)`` with ``z >= 0``.
    """
    n = _count(n)
    _radius(radius)
    dtype, device = _placement(generator, dtype, device)
    d = _band_directions(n, 0.0, 1.0, 0.0, _TWO_PI, generator, dtype, device)
    return _scale(d, radius, radius_uniform_volume, generator, dtype, device)


def sample_ranges(n: int, azimuth_range: Sequence[float] = (0.0, _TWO_PI),
                  elevation_range: Sequence[float] = (0.0, _HALF_PI), radius: Radius = 1.0, *,
                  uniform_area: bool = True, radius_uniform_volume: bool = False,
                  generator: torch.Generator | None = None, dtype: torch.dtype | None = None,
                  device: torch.device | str | None = None) -> torch.Tensor:
    """Positions with azimuth ~ U(azimuth_range) and elevation in ``elevation_range`` (radians).

    Args:
        azimuth_range: ``(a0, a1)``, spanning at most 2 pi; may extend past [-pi, pi].
        elevation_range: ``(e0, e1)`` within ``[-pi/2, pi/2]``, from the horizon.
        uniform_area: ``True`` samples ``sin(elevation) ~ U(sin e0, sin e1)`` -- uniform in
            area on that band of the sphere; ``False`` samples the elevation uniformly in
            angle (denser towards the poles, per unit area).

    Returns:
        ``(N, 3)``.
    """
    n = _count(n)
    a0, a1 = _azimuth_range(azimuth_range)
    e0, e1 = _elevation_range(elevation_range)
    _radius(radius)
    dtype, device = _placement(generator, dtype, device)
    if uniform_area:
        d = _band_directions(n, math.sin(e0), math.sin(e1), a0, a1, generator, dtype, device)
    else:
        el = _uniform(n, e0, e1, generator, dtype, device)
        az = _uniform(n, a0, a1, generator, dtype, device)
        d = spherical_to_cartesian(az, el)
    return _scale(d, radius, radius_uniform_volume, generator, dtype, device)


def _gaussian_1d(n: int, mean: float, std: float, bounds: tuple[float, float] | None, truncate: bool,
                 generator, dtype, device) -> torch.Tensor:
    """``(N,)`` draws of N(mean, std^2), clamped to ``bounds`` or truncated to them (inverse CDF)."""
    if bounds is not None and truncate and std > 0:
        # Sample the truncated normal exactly: u uniform between the CDF values of the bounds.
        # float64 keeps ndtri accurate in the tails; the clamp below guards its extremes.
        lo = torch.special.ndtr(torch.tensor((bounds[0] - mean) / std, dtype=torch.float64))
        hi = torch.special.ndtr(torch.tensor((bounds[1] - mean) / std, dtype=torch.float64))
        u = rand(n, generator, device, torch.float64)
        x = (mean + std * torch.special.ndtri(lo.to(device) + u * (hi - lo).to(device))).to(dtype)
    else:
        x = mean + std * randn(n, generator, device, dtype)
    if bounds is not None:
        x = x.clamp(bounds[0], bounds[1])
    return x


def sample_gaussian(n: int, mean_azimuth: float = 0.0, mean_elevation: float = 0.0,
                    std_azimuth: float = 0.3, std_elevation: float = 0.155, radius: Radius = 1.0, *,
                    azimuth_range: Sequence[float] | None = None,
                    elevation_range: Sequence[float] | None = None, truncate: bool = False,
                    radius_uniform_volume: bool = False, generator: torch.Generator | None = None,
                    dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> torch.Tensor:
    """Positions with Gaussian azimuth and elevation around a mean view (pi-GAN's face prior).

    ``azimuth ~ N(mean_azimuth, std_azimuth^2)`` and ``elevation ~ N(mean_elevation,
    std_elevation^2)``, independently (pi-GAN uses std 0.3 / 0.155 rad about the frontal
    view). Given ``azimuth_range`` / ``elevation_range`` the values are clamped into them
    (pi-GAN's behaviour, which puts mass on the bounds), or, with ``truncate=True``, drawn
    from the normal truncated to them. The elevation is always clamped to ``[-pi/2, pi/2]``
    (pi-GAN clamps its polar angle likewise) so that ``pose_angles`` recovers it.

    Returns:
        ``(N, 3)``.
    """
    n = _count(n)
    for name, std in (("std_azimuth", std_azimuth), ("std_elevation", std_elevation)):
        if not (math.isfinite(std) and std >= 0):
            raise ValueError(f"option {name!r} must be non-negative and finite, got {std!r}")
    for name, mean in (("mean_azimuth", mean_azimuth), ("mean_elevation", mean_elevation)):
        if not math.isfinite(mean):
            raise ValueError(f"option {name!r} must be finite, got {mean!r}")
    if not -_HALF_PI - _ANGLE_SLACK <= mean_elevation <= _HALF_PI + _ANGLE_SLACK:
        raise ValueError(f"option 'mean_elevation' must lie in [-pi/2, pi/2], got {mean_elevation!r}")
    az_bounds = None if azimuth_range is None else _range("azimuth_range", azimuth_range)
    el_bounds = (-_HALF_PI, _HALF_PI) if elevation_range is None else _elevation_range(elevation_range)
    _radius(radius)
    dtype, device = _placement(generator, dtype, device)
    az = _gaussian_1d(n, mean_azimuth, std_azimuth, az_bounds, truncate, generator, dtype, device)
    el = _gaussian_1d(n, mean_elevation, std_elevation, el_bounds, truncate, generator, dtype, device)
    return _scale(spherical_to_cartesian(az, el), radius, radius_uniform_volume, generator, dtype, device)


def sample_graf_prior(n: int, u_range: Sequence[float] = (0.0, 1.0), v_range: Sequence[float] = (0.0, 0.5),
                      radius: Radius = 1.0, *, radius_uniform_volume: bool = False,
                      generator: torch.Generator | None = None, dtype: torch.dtype | None = None,
                      device: torch.device | str | None = None) -> torch.Tensor:
    """GRAF's pose prior: ``u ~ U(u_range)``, ``v ~ U(v_range)``, ``theta = 2 pi u``, ``phi = arccos(1 - 2 v)``.

    Location ``(sin phi cos theta, sin phi sin theta, cos phi)``; ``phi`` is the polar angle
    from +z, so ``cos phi`` is uniform on ``[1 - 2 v_max, 1 - 2 v_min]`` (uniform in area).
    ``v in [0, 0.5]`` is the upper hemisphere, ``[0, 1]`` the full sphere.

    Returns:
        ``(N, 3)``.
    """
    n = _count(n)
    u0, u1 = _range("u_range", u_range, 0.0, 1.0)
    v0, v1 = _range("v_range", v_range, 0.0, 1.0)
    _radius(radius)
    dtype, device = _placement(generator, dtype, device)
    u = _uniform(n, u0, u1, generator, dtype, device)
    v = _uniform(n, v0, v1, generator, dtype, device)
    theta = _TWO_PI * u
    phi = torch.arccos((1.0 - 2.0 * v).clamp(-1.0, 1.0))
    d = torch.stack([torch.sin(phi) * torch.cos(theta), torch.sin(phi) * torch.sin(theta), torch.cos(phi)], -1)
    return _scale(d, radius, radius_uniform_volume, generator, dtype, device)


# ----------------------------------------------------------------------------- positions -> poses
def poses_looking_at(positions: torch.Tensor, target: Vec3 = (0.0, 0.0, 0.0),
                     up: Vec3 = (0.0, 0.0, 1.0)) -> torch.Tensor:
    """Camera-to-world OpenCV poses of cameras at ``positions`` looking at ``target``.

    Args:
        positions: ``(N, 3)`` camera centres (world).
        target: ``(3,)`` or ``(N, 3)`` points looked at.
        up: ``(3,)`` or ``(N, 3)`` world up, sets the roll; pole-safe (see :func:`look_at`).

    Returns:
        ``(N, 4, 4)``.
    """
    return look_at(positions, target=target, up=up, convention="opencv")


def pose_angles(c2w: torch.Tensor, target: Vec3 = (0.0, 0.0, 0.0)
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Azimuth, elevation and radius of camera centres relative to ``target`` (z up).

    ``azimuth = atan2(y, x)`` in ``(-pi, pi]``, ``elevation = atan2(z, hypot(x, y))`` in
    ``[-pi/2, pi/2]`` (positive above the target), ``radius = |centre - target|``.

    Args:
        c2w: ``(..., 4, 4)`` (or ``(..., 3, 4)``) camera-to-world poses.
        target: ``(3,)`` or ``(..., 3)``.

    Returns:
        ``(azimuth (...), elevation (...), radius (...))``.
    """
    centre = c2w[..., :3, 3]
    rel = centre - torch.as_tensor(target, dtype=centre.dtype, device=centre.device)
    x, y, z = rel.unbind(-1)
    return torch.atan2(y, x), torch.atan2(z, torch.hypot(x, y)), rel.norm(dim=-1)


# ----------------------------------------------------------------------------- sampler objects
def _vec3(name: str, value: Vec3, where: str) -> tuple[float, float, float]:
    try:
        t = torch.as_tensor(value, dtype=torch.float64).reshape(-1)
    except (TypeError, ValueError):
        t = None
    if t is None or t.numel() != 3 or not torch.isfinite(t).all():
        raise ValueError(f"{where}: option {name!r} must be 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in t)  # type: ignore[return-value]


class PoseSampler:
    """Base of the configurable pose samplers used by training and the tools.

    A sampler draws camera positions about ``target`` (offsets in the z-up frame of the
    module docstring) and turns them into OpenCV camera-to-world poses looking at
    ``target``. Its options are plain JSON values, and :meth:`describe` returns them so
    ``make_pose_sampler(d["name"], **d["options"])`` rebuilds an identical sampler.

    Subclasses set ``name`` and implement :meth:`_offsets` and :meth:`_extra_options`.

    Args:
        radius: camera distance to ``target``: a float or ``(r_min, r_max)``.
        target: ``(3,)`` point looked at.
        up: ``(3,)`` world up used for the cameras' roll.
        radius_uniform_volume: with a radius range, sample uniformly in shell volume instead
            of uniformly in radius.
    """

    name: ClassVar[str] = ""

    def __init__(self, radius: Radius = 1.0, target: Vec3 = (0.0, 0.0, 0.0), up: Vec3 = (0.0, 0.0, 1.0),
                 radius_uniform_volume: bool = False) -> None:
        where = type(self).__name__
        r0, r1 = _radius(radius, where)
        self.radius: float | tuple[float, float] = r0 if r0 == r1 and not _is_pair(radius) else (r0, r1)
        self.target = _vec3("target", target, where)
        self.up = _vec3("up", up, where)
        if self.up == (0.0, 0.0, 0.0):
            raise ValueError(f"{where}: option 'up' must be non-zero")
        self.radius_uniform_volume = bool(radius_uniform_volume)

    # -- to implement
    def _offsets(self, n: int, generator: torch.Generator | None, dtype: torch.dtype,
                 device: torch.device) -> torch.Tensor:
        """``(N, 3)`` camera positions relative to ``target``."""
        raise NotImplementedError

    def _extra_options(self) -> dict[str, Any]:
        return {}

    # -- public
    def sample_positions(self, n: int, generator: torch.Generator | None = None, *,
                         dtype: torch.dtype | None = None,
                         device: torch.device | str | None = None) -> torch.Tensor:
        """``(N, 3)`` world camera centres (``target`` + sampled offsets)."""
        n = _count(n)
        dtype, device = _placement(generator, dtype, device)
        offsets = self._offsets(n, generator, dtype, device)
        return offsets + torch.tensor(self.target, dtype=dtype, device=device)

    def sample(self, n: int, generator: torch.Generator | None = None, *, dtype: torch.dtype | None = None,
               device: torch.device | str | None = None) -> torch.Tensor:
        """``(N, 4, 4)`` OpenCV camera-to-world poses looking at ``target``."""
        positions = self.sample_positions(n, generator, dtype=dtype, device=device)
        return poses_looking_at(positions, target=self.target, up=self.up)

    def options(self) -> dict[str, Any]:
        """The constructor options, as JSON-serialisable values."""
        radius = list(self.radius) if isinstance(self.radius, tuple) else self.radius
        return {"radius": radius, "target": list(self.target), "up": list(self.up),
                "radius_uniform_volume": self.radius_uniform_volume, **self._extra_options()}

    def describe(self) -> dict[str, Any]:
        """``{"name": registry name, "options": {...}}``, JSON-serialisable."""
        return {"name": self.name, "options": self.options()}

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in self.options().items())
        return f"{type(self).__name__}({opts})"

    # radius sampling shared by the subclasses
    def _scaled(self, directions: torch.Tensor, generator, dtype, device) -> torch.Tensor:
        return _scale(directions, self.radius, self.radius_uniform_volume, generator, dtype, device)


def _is_pair(value: Any) -> bool:
    return not isinstance(value, (int, float)) and not (isinstance(value, torch.Tensor) and value.numel() == 1)


class SphereSampler(PoseSampler):
    """Cameras uniform in area on the whole sphere about ``target`` (see :func:`sample_sphere`)."""

    name = "sphere"

    def _offsets(self, n, generator, dtype, device):
        d = _band_directions(n, -1.0, 1.0, 0.0, _TWO_PI, generator, dtype, device)
        return self._scaled(d, generator, dtype, device)


class HemisphereSampler(PoseSampler):
    """Cameras uniform in area on the upper (z >= 0) hemisphere (see :func:`sample_hemisphere`)."""

    name = "hemisphere"

    def _offsets(self, n, generator, dtype, device):
        d = _band_directions(n, 0.0, 1.0, 0.0, _TWO_PI, generator, dtype, device)
        return self._scaled(d, generator, dtype, device)


class RangeSampler(PoseSampler):
    """Cameras with azimuth / elevation in ranges (radians); see :func:`sample_ranges`.

    Args:
        azimuth_range: ``(a0, a1)``, at most 2 pi wide.
        elevation_range: ``(e0, e1)`` within ``[-pi/2, pi/2]``.
        uniform_area: sample ``sin(elevation)`` uniformly (uniform in area) or the angle.
    """

    name = "ranges"

    def __init__(self, azimuth_range: Sequence[float] = (0.0, _TWO_PI),
                 elevation_range: Sequence[float] = (0.0, _HALF_PI), uniform_area: bool = True,
                 **common: Any) -> None:
        super().__init__(**common)
        where = type(self).__name__
        self.azimuth_range = _azimuth_range(azimuth_range, where)
        self.elevation_range = _elevation_range(elevation_range, where)
        self.uniform_area = bool(uniform_area)

    def _offsets(self, n, generator, dtype, device):
        (a0, a1), (e0, e1) = self.azimuth_range, self.elevation_range
        if self.uniform_area:
            d = _band_directions(n, math.sin(e0), math.sin(e1), a0, a1, generator, dtype, device)
        else:
            el = _uniform(n, e0, e1, generator, dtype, device)
            az = _uniform(n, a0, a1, generator, dtype, device)
            d = spherical_to_cartesian(az, el)
        return self._scaled(d, generator, dtype, device)

    def _extra_options(self):
        return {"azimuth_range": list(self.azimuth_range), "elevation_range": list(self.elevation_range),
                "uniform_area": self.uniform_area}


class GaussianSampler(PoseSampler):
    """Gaussian azimuth / elevation about a mean view, as pi-GAN for faces; see :func:`sample_gaussian`.

    Args:
        mean_azimuth, mean_elevation: the mean view (radians).
        std_azimuth, std_elevation: standard deviations (radians, >= 0).
        azimuth_range, elevation_range: optional bounds; values are clamped into them, or
            drawn from the truncated normal with ``truncate=True``.
    """

    name = "gaussian"

    def __init__(self, mean_azimuth: float = 0.0, mean_elevation: float = 0.0, std_azimuth: float = 0.3,
                 std_elevation: float = 0.155, azimuth_range: Sequence[float] | None = None,
                 elevation_range: Sequence[float] | None = None, truncate: bool = False,
                 **common: Any) -> None:
        super().__init__(**common)
        where = type(self).__name__
        for key, val in (("mean_azimuth", mean_azimuth), ("mean_elevation", mean_elevation)):
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"{where}: option {key!r} must be a finite number, got {val!r}")
        for key, val in (("std_azimuth", std_azimuth), ("std_elevation", std_elevation)):
            if not isinstance(val, (int, float)) or not math.isfinite(val) or val < 0:
                raise ValueError(f"{where}: option {key!r} must be non-negative and finite, got {val!r}")
        if abs(mean_elevation) > _HALF_PI + _ANGLE_SLACK:
            raise ValueError(f"{where}: option 'mean_elevation' must lie in [-pi/2, pi/2], got {mean_elevation!r}")
        self.mean_azimuth, self.mean_elevation = float(mean_azimuth), float(mean_elevation)
        self.std_azimuth, self.std_elevation = float(std_azimuth), float(std_elevation)
        self.azimuth_range = None if azimuth_range is None else _range("azimuth_range", azimuth_range, where=where)
        self.elevation_range = None if elevation_range is None else _elevation_range(elevation_range, where)
        self.truncate = bool(truncate)

    def _offsets(self, n, generator, dtype, device):
        d = sample_gaussian(n, self.mean_azimuth, self.mean_elevation, self.std_azimuth, self.std_elevation,
                            1.0, azimuth_range=self.azimuth_range, elevation_range=self.elevation_range,
                            truncate=self.truncate, generator=generator, dtype=dtype, device=device)
        return self._scaled(d, generator, dtype, device)

    def _extra_options(self):
        return {"mean_azimuth": self.mean_azimuth, "mean_elevation": self.mean_elevation,
                "std_azimuth": self.std_azimuth, "std_elevation": self.std_elevation,
                "azimuth_range": None if self.azimuth_range is None else list(self.azimuth_range),
                "elevation_range": None if self.elevation_range is None else list(self.elevation_range),
                "truncate": self.truncate}


class GRAFPriorSampler(PoseSampler):
    """GRAF's prior, ``u ~ U(u_range)``, ``v ~ U(v_range)``; see :func:`sample_graf_prior`."""

    name = "grafprior"

    def __init__(self, u_range: Sequence[float] = (0.0, 1.0), v_range: Sequence[float] = (0.0, 0.5),
                 **common: Any) -> None:
        super().__init__(**common)
        where = type(self).__name__
        self.u_range = _range("u_range", u_range, 0.0, 1.0, where)
        self.v_range = _range("v_range", v_range, 0.0, 1.0, where)

    def _offsets(self, n, generator, dtype, device):
        d = sample_graf_prior(n, self.u_range, self.v_range, 1.0, generator=generator, dtype=dtype, device=device)
        return self._scaled(d, generator, dtype, device)

    def _extra_options(self):
        return {"u_range": list(self.u_range), "v_range": list(self.v_range)}


_REGISTRY: dict[str, type[PoseSampler]] = {}


def register_pose_sampler(name: str, cls: type[PoseSampler], *, overwrite: bool = False) -> None:
    """Make ``cls`` available as ``make_pose_sampler(name, ...)``.

    ``cls`` must subclass :class:`PoseSampler`; its ``name`` attribute is set to ``name`` so
    that ``describe()`` round-trips. Re-registering a taken name needs ``overwrite=True``.
    """
    if not (isinstance(cls, type) and issubclass(cls, PoseSampler)):
        raise TypeError(f"register_pose_sampler: {cls!r} is not a PoseSampler subclass")
    if not name or not isinstance(name, str):
        raise ValueError(f"register_pose_sampler: name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and _REGISTRY[name] is not cls and not overwrite:
        raise ValueError(f"pose sampler {name!r} is already registered ({_REGISTRY[name].__name__}); "
                         "pass overwrite=True to replace it")
    cls.name = name
    _REGISTRY[name] = cls


def unregister_pose_sampler(name: str) -> None:
    """Forget the sampler registered as ``name`` (no error when there is none)."""
    _REGISTRY.pop(name, None)


def available_pose_samplers() -> list[str]:
    """Sorted registered sampler names."""
    return sorted(_REGISTRY)


def _accepted_options(cls: type[PoseSampler]) -> set[str]:
    names: set[str] = set()
    for klass in cls.__mro__:
        if klass is object or "__init__" not in vars(klass):
            continue
        for p in inspect.signature(klass.__init__).parameters.values():
            if p.name != "self" and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
                names.add(p.name)
    return names


def make_pose_sampler(name: str, **options: Any) -> PoseSampler:
    """Build a registered pose sampler by name: 'sphere', 'hemisphere', 'ranges', 'gaussian', 'grafprior'.

    Raises:
        ValueError: for an unknown name (listing the valid ones), an unknown option (listing
            the accepted ones) or a bad option value (naming the option).
    """
    if name not in _REGISTRY:
        valid = ", ".join(repr(k) for k in available_pose_samplers())
        raise ValueError(f"unknown pose sampler {name!r}; valid names: {valid}")
    cls = _REGISTRY[name]
    accepted = _accepted_options(cls)
    unknown = sorted(set(options) - accepted)
    if unknown:
        raise ValueError(f"pose sampler {name!r} has no option(s) {', '.join(map(repr, unknown))}; "
                         f"accepted options: {', '.join(sorted(accepted))}")
    return cls(**options)


for _cls in (SphereSampler, HemisphereSampler, RangeSampler, GaussianSampler, GRAFPriorSampler):
    register_pose_sampler(_cls.name, _cls)


# ----------------------------------------------------------------------------- deterministic paths
def _path_fraction(n: int, endpoint: bool, dtype, device) -> torch.Tensor:
    """``(n,)`` fractions ``i / n`` (a closed loop, the first frame not repeated) or ``i / (n - 1)``."""
    denom = max(n - 1, 1) if endpoint else max(n, 1)
    return torch.arange(n, dtype=torch.float64, device=device).div(denom).to(dtype)


def orbit_poses(n: int, radius: float = 4.0, elevation: float = math.radians(30.0), azimuth_start: float = 0.0,
                target: Vec3 = (0.0, 0.0, 0.0), up: Vec3 = (0.0, 0.0, 1.0), endpoint: bool = False, *,
                dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> torch.Tensor:
    """A circle of cameras at fixed elevation and radius about ``target``, azimuth increasing.

    Frame ``i`` has azimuth ``azimuth_start + 2 pi i / n`` (``endpoint=False``: loops without
    repeating the first frame) or ``2 pi i / (n - 1)`` (``endpoint=True``: last frame = first).

    Returns:
        ``(n, 4, 4)`` OpenCV camera-to-world poses looking at ``target``.
    """
    n = _count(n)
    r, _ = _radius(radius)
    if not abs(elevation) <= _HALF_PI + _ANGLE_SLACK:
        raise ValueError(f"option 'elevation' must lie in [-pi/2, pi/2], got {elevation!r}")
    dtype, device = _placement(None, dtype, device)
    t = _path_fraction(n, endpoint, torch.float64, device)
    az = azimuth_start + _TWO_PI * t
    el = torch.full_like(az, max(-_HALF_PI, min(_HALF_PI, float(elevation))))
    pos = spherical_to_cartesian(az, el, r).to(dtype) + torch.as_tensor(target, dtype=dtype, device=device)
    return poses_looking_at(pos, target, up)


def spiral_poses(n: int, radius: float = 4.0, elevation_range: Sequence[float] = (math.radians(10.0),
                 math.radians(50.0)), turns: float = 2.0, mode: str = "oscillate", azimuth_start: float = 0.0,
                 target: Vec3 = (0.0, 0.0, 0.0), up: Vec3 = (0.0, 0.0, 1.0), endpoint: bool = False, *,
                 dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> torch.Tensor:
    """Cameras sweeping ``turns`` full turns of azimuth while the elevation moves in a range.

    With ``t = i / n`` (or ``i / (n - 1)`` with ``endpoint=True``) the azimuth is
    ``azimuth_start + 2 pi turns t`` and the elevation

    * ``mode="oscillate"``: ``mid + half * sin(2 pi t)`` -- one full up-and-down cycle over
      the path, so a whole number of turns loops seamlessly;
    * ``mode="ramp"``: ``e0 + (e1 - e0) t`` -- a helix from ``e0`` towards ``e1``.

    Returns:
        ``(n, 4, 4)`` OpenCV camera-to-world poses looking at ``target``.
    """
    n = _count(n)
    r, _ = _radius(radius)
    e0, e1 = _elevation_range(elevation_range)
    if mode not in ("oscillate", "ramp"):
        raise ValueError(f"option 'mode' must be 'oscillate' or 'ramp', got {mode!r}")
    if not math.isfinite(turns):
        raise ValueError(f"option 'turns' must be finite, got {turns!r}")
    dtype, device = _placement(None, dtype, device)
    t = _path_fraction(n, endpoint, torch.float64, device)
    az = azimuth_start + _TWO_PI * turns * t
    if mode == "oscillate":
        el = 0.5 * (e0 + e1) + 0.5 * (e1 - e0) * torch.sin(_TWO_PI * t)
    else:
        el = e0 + (e1 - e0) * t
    pos = spherical_to_cartesian(az, el, r).to(dtype) + torch.as_tensor(target, dtype=dtype, device=device)
    return poses_looking_at(pos, target, up)


def _normalize(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True)


def average_pose(c2w: torch.Tensor) -> torch.Tensor:
    """The NeRF/LLFF "average pose" of OpenCV camera-to-world poses.

    Centre: the mean camera centre; forward (z): the normalised sum of the cameras' z axes;
    x: ``normalize(sum(y) x z)``; y: ``z x x`` -- the OpenCV-axes form of LLFF's ``poses_avg``
    (which works in OpenGL axes with the summed up vector ``-sum(y)``).

    Args:
        c2w: ``(N, 4, 4)`` or ``(N, 3, 4)``.

    Returns:
        ``(4, 4)``.
    """
    centre = c2w[:, :3, 3].mean(0)
    forward = _normalize(c2w[:, :3, 2].sum(0))
    down_sum = c2w[:, :3, 1].sum(0)
    right = _normalize(torch.linalg.cross(down_sum, forward, dim=-1))
    down = torch.linalg.cross(forward, right, dim=-1)
    out = torch.eye(4, dtype=c2w.dtype, device=c2w.device)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = right, down, forward, centre
    return out


def optical_axes_focus(c2w: torch.Tensor) -> torch.Tensor:
    """The point closest (least squares) to all cameras' optical axes, ``(3,)``.

    Solves ``sum_i (I - d_i d_i^T) (p - o_i) = 0`` for centres ``o_i`` and unit viewing
    directions ``d_i``: the scene centre a ring of cameras looks at. When the axes are all
    parallel (a forward-facing rig with no convergence) the system is singular and the mean
    camera centre is returned.

    Args:
        c2w: ``(N, 4, 4)`` camera-to-world poses (OpenCV axes).
    """
    d = _normalize(c2w[:, :3, 2])
    o = c2w[:, :3, 3]
    proj = torch.eye(3, dtype=c2w.dtype, device=c2w.device) - d[:, :, None] * d[:, None, :]
    a = proj.sum(0)
    b = (proj @ o[..., None]).sum(0)[:, 0]
    if torch.linalg.matrix_rank(a) < 3:
        return o.mean(0)
    return torch.linalg.solve(a, b)


def llff_spiral_path(c2w: torch.Tensor, bounds: torch.Tensor, n_frames: int | None = None,
                     n_rots: float | None = None, zrate: float = 0.5, path_zflat: bool = False) -> torch.Tensor:
    """NeRF's LLFF spiral render path (``render_path_spiral``), re-derived in OpenCV camera axes.

    The original works in OpenGL axes (camera looks along -z, y up). With the average pose
    ``A`` (:func:`average_pose`) and ``t_k = 2 pi n_rots k / n_frames``:

    * focus depth ``f = 1 / ((1 - 0.75) / close + 0.75 / inf)``, ``close = 0.9 min(bounds)``,
      ``inf = 5 max(bounds)``;
    * radii ``r`` = 90th percentile (linear interpolation, as ``np.percentile``) of the
      absolute camera centres expressed in ``A``'s frame (NeRF uses the world centres of
      recentred poses, where ``A`` is the identity -- the same values; ours is also
      invariant to a rigid change of world frame);
    * frame centre ``c_k = A @ [cos(t) r_x, +sin(t) r_y, +sin(t zrate) r_z, 1]`` (OpenGL:
      ``-sin``, ``-sin``; both y and z flip between the conventions), looking at the focus
      point ``A @ [0, 0, +f, 1]`` (OpenGL ``-f``), with up vector ``-normalize(sum of the
      cameras' y axes)`` -- the OpenGL ``up`` exactly, so the roll matches too.

    ``path_zflat=True`` (NeRF's flat variant for forward-facing scenes) moves ``A`` forward
    by ``0.1 close``, sets ``r_z = 0`` and, unless given, uses one rotation and 60 frames.

    Args:
        c2w: ``(N, 4, 4)`` or ``(N, 3, 4)`` OpenCV camera-to-world poses (recentred or not).
        bounds: ``(N, 2)`` per-image near / far depths.
        n_frames: path length (default 120, or 60 with ``path_zflat``).
        n_rots: turns around the spiral (default 2, or 1 with ``path_zflat``).
        zrate: frequency of the z oscillation relative to the turns.

    Returns:
        ``(n_frames, 4, 4)`` OpenCV camera-to-world poses.
    """
    if c2w.ndim != 3 or c2w.shape[-2:] not in ((4, 4), (3, 4)) or c2w.shape[0] < 1:
        raise ValueError(f"llff_spiral_path: expected c2w of shape (N, 4, 4), got {tuple(c2w.shape)}")
    bounds = torch.as_tensor(bounds, dtype=c2w.dtype, device=c2w.device)
    if bounds.numel() == 0 or bounds.min() <= 0:
        raise ValueError("llff_spiral_path: option 'bounds' must be non-empty and positive")
    if n_frames is None:
        n_frames = 60 if path_zflat else 120
    if n_rots is None:
        n_rots = 1.0 if path_zflat else 2.0
    n_frames = _count(n_frames)

    avg = average_pose(c2w)
    close_depth, inf_depth = 0.9 * bounds.min(), 5.0 * bounds.max()
    dt = 0.75
    focal = 1.0 / ((1.0 - dt) / close_depth + dt / inf_depth)

    # Camera centres in the average camera's frame.
    rel = (c2w[:, :3, 3] - avg[:3, 3]) @ avg[:3, :3]
    rads = torch.quantile(rel.abs(), 0.9, dim=0)
    if path_zflat:
        avg = avg.clone()
        avg[:3, 3] = avg[:3, 3] + 0.1 * close_depth * avg[:3, 2]  # OpenGL: -0.1 close along its +z (back)
        rads = rads * torch.tensor([1.0, 1.0, 0.0], dtype=rads.dtype, device=rads.device)

    up = -_normalize(c2w[:, :3, 1].sum(0))
    theta = _TWO_PI * n_rots * torch.arange(n_frames, dtype=c2w.dtype, device=c2w.device) / max(n_frames, 1)
    local = torch.stack([torch.cos(theta) * rads[0], torch.sin(theta) * rads[1],
                         torch.sin(theta * zrate) * rads[2]], -1)
    centres = local @ avg[:3, :3].T + avg[:3, 3]
    focus = avg[:3, 3] + focal * avg[:3, 2]
    return poses_looking_at(centres, focus, up)
