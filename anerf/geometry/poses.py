"""Camera-pose samplers: random camera positions about a target, the poses looking at it, and the
registry that builds a sampler by name.

Conventions (see docs/architecture.md and :mod:`anerf.geometry.conventions`; shared by
:mod:`anerf.geometry.spherical` and :mod:`anerf.geometry.camera_paths`):

* **World**: right-handed, **z up**. Directions are parametrised by
  ``azimuth`` -- the angle in the xy-plane measured from **+x towards +y** (counter-clockwise
  seen from above), ``atan2(y, x)`` -- and ``elevation`` -- the angle above the horizon
  (xy-plane), **positive towards +z**, in ``[-pi/2, pi/2]``. All angles are in radians::

      position = radius * (cos(el) cos(az), cos(el) sin(az), sin(el))

  The GRAF prior's polar angle ``phi`` is measured from +z, so ``elevation = pi/2 - phi`` and
  its ``theta`` is our azimuth.
* **Poses**: camera-to-world ``(N, 4, 4)`` with OpenCV camera axes (x right, y down,
  z forward); every sampled camera looks at its ``target`` through :func:`~anerf.geometry.look_at`, which is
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

from anerf.geometry.pose_options import (
    ANGLE_SLACK,
    HALF_PI,
    TWO_PI,
    Radius,
    Vec3,
    check_azimuth_range,
    check_count,
    check_elevation_range,
    check_radius,
    check_range,
    resolve_placement,
)
from anerf.geometry.spherical import pose_angles, poses_looking_at, spherical_to_cartesian
from .random import rand, randn

__all__ = [
    "sample_radius",
    "sample_sphere",
    "sample_hemisphere",
    "sample_ranges",
    "sample_gaussian",
    "sample_graf_prior",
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
    "canonical_view",
]


# ----------------------------------------------------------------------------- radii, directions
def _uniform(n: int, lo: float, hi: float, generator, dtype, device) -> torch.Tensor:
    """``(N,)`` samples of U(lo, hi)."""
    return lo + (hi - lo) * rand(n, generator, device, dtype)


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
    n = check_count(n)
    dtype, device = resolve_placement(generator, dtype, device)
    r0, r1 = check_radius(radius)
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
    n = check_count(n)
    check_radius(radius)
    dtype, device = resolve_placement(generator, dtype, device)
    d = _band_directions(n, -1.0, 1.0, 0.0, TWO_PI, generator, dtype, device)
    return _scale(d, radius, radius_uniform_volume, generator, dtype, device)


def sample_hemisphere(n: int, radius: Radius = 1.0, *, radius_uniform_volume: bool = False,
                      generator: torch.Generator | None = None, dtype: torch.dtype | None = None,
                      device: torch.device | str | None = None) -> torch.Tensor:
    """Positions uniform in area on the upper (z >= 0) hemisphere: z ~ U(0, 1), azimuth ~ U(0, 2 pi).

    Returns:
        ``(N, 3)`` with ``z >= 0``.
    """
    n = check_count(n)
    check_radius(radius)
    dtype, device = resolve_placement(generator, dtype, device)
    d = _band_directions(n, 0.0, 1.0, 0.0, TWO_PI, generator, dtype, device)
    return _scale(d, radius, radius_uniform_volume, generator, dtype, device)


def sample_ranges(n: int, azimuth_range: Sequence[float] = (0.0, TWO_PI),
                  elevation_range: Sequence[float] = (0.0, HALF_PI), radius: Radius = 1.0, *,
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
    n = check_count(n)
    a0, a1 = check_azimuth_range(azimuth_range)
    e0, e1 = check_elevation_range(elevation_range)
    check_radius(radius)
    dtype, device = resolve_placement(generator, dtype, device)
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
    n = check_count(n)
    for name, std in (("std_azimuth", std_azimuth), ("std_elevation", std_elevation)):
        if not (math.isfinite(std) and std >= 0):
            raise ValueError(f"option {name!r} must be non-negative and finite, got {std!r}")
    for name, mean in (("mean_azimuth", mean_azimuth), ("mean_elevation", mean_elevation)):
        if not math.isfinite(mean):
            raise ValueError(f"option {name!r} must be finite, got {mean!r}")
    if not -HALF_PI - ANGLE_SLACK <= mean_elevation <= HALF_PI + ANGLE_SLACK:
        raise ValueError(f"option 'mean_elevation' must lie in [-pi/2, pi/2], got {mean_elevation!r}")
    az_bounds = None if azimuth_range is None else check_range("azimuth_range", azimuth_range)
    el_bounds = (-HALF_PI, HALF_PI) if elevation_range is None else check_elevation_range(elevation_range)
    check_radius(radius)
    dtype, device = resolve_placement(generator, dtype, device)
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
    n = check_count(n)
    u0, u1 = check_range("u_range", u_range, 0.0, 1.0)
    v0, v1 = check_range("v_range", v_range, 0.0, 1.0)
    check_radius(radius)
    dtype, device = resolve_placement(generator, dtype, device)
    u = _uniform(n, u0, u1, generator, dtype, device)
    v = _uniform(n, v0, v1, generator, dtype, device)
    theta = TWO_PI * u
    phi = torch.arccos((1.0 - 2.0 * v).clamp(-1.0, 1.0))
    d = torch.stack([torch.sin(phi) * torch.cos(theta), torch.sin(phi) * torch.sin(theta), torch.cos(phi)], -1)
    return _scale(d, radius, radius_uniform_volume, generator, dtype, device)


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
        r0, r1 = check_radius(radius, where)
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
        n = check_count(n)
        dtype, device = resolve_placement(generator, dtype, device)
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
        d = _band_directions(n, -1.0, 1.0, 0.0, TWO_PI, generator, dtype, device)
        return self._scaled(d, generator, dtype, device)


class HemisphereSampler(PoseSampler):
    """Cameras uniform in area on the upper (z >= 0) hemisphere (see :func:`sample_hemisphere`)."""

    name = "hemisphere"

    def _offsets(self, n, generator, dtype, device):
        d = _band_directions(n, 0.0, 1.0, 0.0, TWO_PI, generator, dtype, device)
        return self._scaled(d, generator, dtype, device)


class RangeSampler(PoseSampler):
    """Cameras with azimuth / elevation in ranges (radians); see :func:`sample_ranges`.

    Args:
        azimuth_range: ``(a0, a1)``, at most 2 pi wide.
        elevation_range: ``(e0, e1)`` within ``[-pi/2, pi/2]``.
        uniform_area: sample ``sin(elevation)`` uniformly (uniform in area) or the angle.
    """

    name = "ranges"

    def __init__(self, azimuth_range: Sequence[float] = (0.0, TWO_PI),
                 elevation_range: Sequence[float] = (0.0, HALF_PI), uniform_area: bool = True,
                 **common: Any) -> None:
        super().__init__(**common)
        where = type(self).__name__
        self.azimuth_range = check_azimuth_range(azimuth_range, where)
        self.elevation_range = check_elevation_range(elevation_range, where)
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
        if abs(mean_elevation) > HALF_PI + ANGLE_SLACK:
            raise ValueError(f"{where}: option 'mean_elevation' must lie in [-pi/2, pi/2], got {mean_elevation!r}")
        self.mean_azimuth, self.mean_elevation = float(mean_azimuth), float(mean_elevation)
        self.std_azimuth, self.std_elevation = float(std_azimuth), float(std_elevation)
        self.azimuth_range = None if azimuth_range is None else check_range("azimuth_range", azimuth_range, where=where)
        self.elevation_range = None if elevation_range is None else check_elevation_range(elevation_range, where)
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
        self.u_range = check_range("u_range", u_range, 0.0, 1.0, where)
        self.v_range = check_range("v_range", v_range, 0.0, 1.0, where)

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


# ----------------------------------------------------------------------------- a prior's canonical view
def canonical_view(sampler: PoseSampler, n_probe: int = 2048) -> tuple[float, float, float, float]:
    """Median ``(azimuth, elevation, radius)`` of the pose prior and the prior's target z (radians, scene units).

    ``n_probe`` poses drawn with seed 0 in float64; the azimuth's median is circular (taken relative
    to the mean direction). The view ``anerf sample`` and the viewer show a generator from.
    """
    c2w = sampler.sample(n_probe, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    az, el, r = pose_angles(c2w, target=sampler.target)
    # circular median of the azimuth: median of the angle relative to the mean direction
    mean = torch.atan2(torch.sin(az).mean(), torch.cos(az).mean())
    rel = torch.remainder(az - mean + torch.pi, 2 * torch.pi) - torch.pi
    return float(mean + rel.median()), float(el.median()), float(r.median()), float(sampler.target[2])
