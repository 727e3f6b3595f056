"""Closed convex prisms, the building blocks of the procedural chairs (:mod:`anerf.data.meshes.procedural_chairs`).

A convex counter-clockwise polygon (a regular polygon, a rectangle, a rounded rectangle) is
extruded along z into a watertight convex solid (:func:`prism`), then moved by an affine map with
a positive determinant, so the faces stay wound outwards: straight bars between two points
(:func:`bar`) and near-vertical posts with horizontal end faces (:func:`post`). Every function
returns plain ``numpy`` arrays -- vertices ``(V, 3)`` and faces ``(F, 3)`` -- in the caller's units.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["affine", "bar", "post", "prism", "rectangle", "regular_polygon", "rounded_rectangle"]


def regular_polygon(n: int, radius: float, phase: float = 0.0) -> np.ndarray:
    """``(n, 2)`` counter-clockwise polygon on a circle."""
    a = phase + 2.0 * np.pi * np.arange(n) / n
    return radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def rectangle(hw: float, hd: float) -> np.ndarray:
    """``(4, 2)`` CCW rectangle of half-width ``hw`` (x) and half-depth ``hd`` (y), centred on the origin."""
    return np.array([[-hw, -hd], [hw, -hd], [hw, hd], [-hw, hd]], dtype=np.float64)


def rounded_rectangle(hw: float, hd: float, r: float, n_arc: int = 6) -> np.ndarray:
    """``(4 n_arc, 2)`` CCW outline; ``r`` strictly below min(hw, hd) keeps straight edges."""
    r = min(r, 0.98 * min(hw, hd))
    if r <= 1e-6:
        return rectangle(hw, hd)
    pts = []
    centres = [(hw - r, -hd + r), (hw - r, hd - r), (-hw + r, hd - r), (-hw + r, -hd + r)]
    for k, (cx, cy) in enumerate(centres):  # corners in CCW order, starting bottom-right
        a = -np.pi / 2 + k * np.pi / 2 + np.linspace(0.0, np.pi / 2, n_arc)
        pts.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1))
    return np.concatenate(pts)


def _profile(kind: str, size: float, sections: int = 12) -> np.ndarray:
    """Cross-section of a bar: a square of side ``size`` or a circle of diameter ``size``."""
    if kind == "square":
        return rectangle(size / 2, size / 2)
    return regular_polygon(sections, size / 2)


def prism(poly: np.ndarray, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """Extrude a convex CCW polygon ``(N, 2)`` from z0 to z1 (z1 > z0).

    Returns vertices ``(2N, 3)`` (bottom ring, then top ring) and outward-wound faces
    ``(4N - 4, 3)``: a closed, watertight, convex solid.
    """
    n = len(poly)
    v = np.concatenate([np.column_stack([poly, np.full(n, z0)]),
                        np.column_stack([poly, np.full(n, z1)])])
    i = np.arange(n)
    j = (i + 1) % n
    sides = np.concatenate([np.stack([i, j, j + n], 1), np.stack([i, j + n, i + n], 1)])
    fan = np.arange(1, n - 1)
    top = np.stack([np.full(n - 2, n), fan + n, fan + 1 + n], 1)
    bottom = np.stack([np.zeros(n - 2, int), fan + 1, fan], 1)
    return v, np.concatenate([sides, top, bottom])


def affine(v: np.ndarray, m: np.ndarray, t: Sequence[float]) -> np.ndarray:
    """``v @ m.T + t`` for ``(N, 3)`` points; callers keep det(m) > 0 so winding stays outward."""
    return v @ np.asarray(m, dtype=np.float64).T + np.asarray(t, dtype=np.float64)


def _frame(direction: np.ndarray) -> np.ndarray:
    """Rotation whose third column is ``direction`` and first column is horizontal, so square
    bars lie flat (a rung's top face stays horizontal)."""
    d = direction / np.linalg.norm(direction)
    u = np.cross([0.0, 0.0, 1.0], d)
    if np.linalg.norm(u) < 1e-8:  # vertical bar
        u = np.array([1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    return np.column_stack([u, np.cross(d, u), d])


def bar(p0: Sequence[float], p1: Sequence[float], profile: str, size: float,
         height: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A straight bar between two points; ``height`` (square only) makes a flat slat
    of ``size`` x ``height`` (horizontal x vertical)."""
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    length = float(np.linalg.norm(p1 - p0))
    poly = _profile(profile, size)
    if height is not None and profile == "square":
        poly = rectangle(size / 2, height / 2)
    v, f = prism(poly, 0.0, length)
    return affine(v, _frame(p1 - p0), p0), f


def post(bottom: Sequence[float], top: Sequence[float], profile: str, size: float,
          taper: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A near-vertical member with horizontal end faces (a sheared prism), so a splayed leg
    stands flat on the floor and meets the seat flat. ``taper`` scales the bottom section."""
    b, t = np.asarray(bottom, np.float64), np.asarray(top, np.float64)
    h = t[2] - b[2]
    v, f = prism(_profile(profile, size, sections=14), 0.0, h)
    v[: len(v) // 2, :2] *= taper  # bottom ring
    shear = np.array([[1.0, 0.0, (t[0] - b[0]) / h], [0.0, 1.0, (t[1] - b[1]) / h],
                      [0.0, 0.0, 1.0]])
    return affine(v, shear, b), f
