"""A parametric CAD chair generator, deterministic from an integer seed.

Chair frame (before normalisation, units: metres)
-------------------------------------------------
* right-handed, **z up**, the floor is the plane z = 0 (every base part starts there);
* the chair **faces -y**: a person sitting looks towards -y, the back is on the +y side;
  x is the chair's width (left-right);
* the seat is centred on the z axis (x = y = 0).

This matches a y-up ShapeNet model (facing +z) after
:func:`anerf.data.meshes.rotate_y_up_to_z_up`.

:func:`build_chair_mesh` then normalises with ``normalise_mesh(mode="cube")``: the bounding box
is centred at the origin and its largest half-extent is 1, so the chair fits [-1, 1]^3, z stays
up, the front stays -y and the floor is the mesh's lowest z (``mesh.bounds[0, 2]``).

Every part is a closed convex prism (a convex polygon extruded, then moved by an affine map:
boxes, cylinders, tapered / splayed legs, rounded-rectangle and elliptic slabs; the primitives are
in :mod:`anerf.data.meshes.prisms`), so each part is
watertight on its own; parts overlap where they join and are concatenated without merging.
Colours are per-vertex RGBA from the appearance parameters; ``roughness`` / ``metallic`` are in
``mesh.metadata["pbr"]`` for the renderer.

Shape and appearance are separate parameter groups (:meth:`ChairParams.shape_params`,
:meth:`ChairParams.appearance_params`) drawn from independent random streams, so appearance
never changes geometry (the ξs / ξa split of docs/architecture.md).
"""

from __future__ import annotations

import colorsys
import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import trimesh

from anerf.data.meshes.loading import normalise_mesh
from anerf.data.meshes.prisms import affine, bar, post, prism, rectangle, regular_polygon, rounded_rectangle

__all__ = [
    "BACK_STYLES",
    "BASE_TYPES",
    "LEG_PROFILES",
    "PEDESTAL_FEET",
    "SEAT_SHAPES",
    "ChairParams",
    "ChairPart",
    "build_chair_mesh",
    "build_chair_parts",
    "procedural_chair",
    "sample_chair_params",
]

SEAT_SHAPES = ("rectangular", "rounded", "round")
BASE_TYPES = ("four_legs", "three_legs", "pedestal", "sled")
LEG_PROFILES = ("square", "round", "tapered")
PEDESTAL_FEET = ("star", "disc")
BACK_STYLES = ("solid", "slatted", "ladder", "none")

Color = tuple[float, float, float]
_APPEARANCE = {"appearance": True}


@dataclasses.dataclass(frozen=True)
class ChairParams:
    """All factors of one chair. Lengths in metres, angles in radians, colours RGB in [0, 1].

    Shape fields (everything not marked appearance) decide the geometry; appearance fields
    (``seat_color``, ``frame_color``, ``back_color``, ``roughness``, ``metallic``) only colours.
    Fields that a style does not use (e.g. ``back_slats`` for a solid back) are still sampled
    and stored so every chair has the same parameter vector.
    """

    # seat: top of the seat at z = seat_height
    seat_shape: str = "rectangular"  # one of SEAT_SHAPES
    seat_width: float = 0.46  # x extent
    seat_depth: float = 0.44  # y extent
    seat_thickness: float = 0.04
    seat_height: float = 0.45
    seat_corner_radius: float = 0.3  # 'rounded': fraction of the smaller half-size
    # base
    base_type: str = "four_legs"  # one of BASE_TYPES
    leg_profile: str = "square"  # one of LEG_PROFILES; also the profile of frame bars
    leg_thickness: float = 0.04  # side (square) or diameter (round) at the top
    leg_splay: float = 0.0  # outward lean of legs from vertical
    leg_inset: float = 0.85  # leg position as a fraction of the seat's half-size
    leg_taper: float = 0.6  # 'tapered': bottom / top thickness
    stretchers: bool = False  # bars joining the legs (legs / sled)
    stretcher_height: float = 0.3  # as a fraction of the leg height
    pedestal_foot: str = "star"  # one of PEDESTAL_FEET
    pedestal_column_radius: float = 0.035
    foot_radius: float = 0.28
    foot_thickness: float = 0.03
    star_arms: int = 5
    # back: measured from the seat top, hinged at the rear edge of the seat
    back_style: str = "solid"  # one of BACK_STYLES ('none': a stool)
    back_height: float = 0.45
    back_tilt: float = 0.15  # backwards lean from vertical
    back_thickness: float = 0.03
    back_width_ratio: float = 0.9  # back width / seat width
    back_corner_radius: float = 0.2  # 'solid': fraction of the panel's smaller half-size
    back_gap: float = 0.0  # 'solid': open fraction of back_height above the seat
    back_slats: int = 4  # 'slatted': vertical slats
    back_rungs: int = 3  # 'ladder': horizontal rungs
    # arms (ignored for stools)
    arm_rests: bool = False
    arm_height: float = 0.22  # above the seat top
    arm_width: float = 0.05
    # appearance
    seat_color: Color = dataclasses.field(default=(0.55, 0.35, 0.2), metadata=_APPEARANCE)
    frame_color: Color = dataclasses.field(default=(0.3, 0.2, 0.12), metadata=_APPEARANCE)
    back_color: Color = dataclasses.field(default=(0.55, 0.35, 0.2), metadata=_APPEARANCE)
    roughness: float = dataclasses.field(default=0.7, metadata=_APPEARANCE)
    metallic: float = dataclasses.field(default=0.0, metadata=_APPEARANCE)

    def __post_init__(self) -> None:
        # normalise types (JSON gives lists and ints) so equality and hashing are exact
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_color"):
                v = tuple(float(c) for c in v)
                if len(v) != 3 or not all(0.0 <= c <= 1.0 for c in v):
                    raise ValueError(f"{f.name} must be 3 floats in [0, 1], got {v}")
            elif f.type in ("float", float):
                v = float(v)
                if not math.isfinite(v):
                    raise ValueError(f"{f.name} must be finite, got {v}")
            elif f.type in ("int", int):
                v = int(v)
            elif f.type in ("bool", bool):
                v = bool(v)
            object.__setattr__(self, f.name, v)
        for name, options in (
            ("seat_shape", SEAT_SHAPES),
            ("base_type", BASE_TYPES),
            ("leg_profile", LEG_PROFILES),
            ("pedestal_foot", PEDESTAL_FEET),
            ("back_style", BACK_STYLES),
        ):
            if getattr(self, name) not in options:
                raise ValueError(f"{name} must be one of {options}, got {getattr(self, name)!r}")
        positive = ("seat_width", "seat_depth", "seat_thickness", "leg_thickness",
                    "pedestal_column_radius", "foot_radius", "foot_thickness", "back_height",
                    "back_thickness", "arm_height", "arm_width")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.seat_height > self.seat_thickness + 0.05:
            raise ValueError("seat_height must exceed seat_thickness by at least 0.05")
        for name in ("seat_corner_radius", "back_corner_radius", "back_gap", "stretcher_height",
                     "leg_inset", "leg_taper", "back_width_ratio", "roughness", "metallic"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.star_arms < 3 or self.back_slats < 1 or self.back_rungs < 1:
            raise ValueError("star_arms >= 3, back_slats >= 1 and back_rungs >= 1 required")

    @classmethod
    def appearance_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("appearance"))

    @classmethod
    def shape_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if not f.metadata.get("appearance"))

    def shape_params(self) -> dict[str, Any]:
        """The geometry factors (JSON-serialisable dict)."""
        return {k: v for k, v in self.to_dict().items() if k in self.shape_names()}

    def appearance_params(self) -> dict[str, Any]:
        """The colour / material factors (JSON-serialisable dict)."""
        return {k: v for k, v in self.to_dict().items() if k in self.appearance_names()}

    def with_appearance(self, other: ChairParams | dict[str, Any]) -> ChairParams:
        """This shape with another chair's (or a dict's) appearance."""
        app = other.appearance_params() if isinstance(other, ChairParams) else dict(other)
        return dataclasses.replace(self, **app)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: str, float, int, bool and lists (colours)."""
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ChairParams:
        """Inverse of :meth:`to_dict`; unknown keys are an error, missing ones take defaults."""
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown ChairParams fields: {sorted(unknown)}")
        return cls(**d)


# --------------------------------------------------------------------------- sampling


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _choice(rng: np.random.Generator, options: Sequence[str]) -> str:
    return str(options[int(rng.integers(len(options)))])


def _sample_color(rng: np.random.Generator) -> Color:
    """A furniture-like colour: wood, neutral, or vivid (about 1/3 each)."""
    kind = rng.random()
    if kind < 0.35:  # wood tones
        h, s, v = _u(rng, 0.05, 0.11), _u(rng, 0.35, 0.8), _u(rng, 0.25, 0.85)
    elif kind < 0.65:  # black, greys, white
        h, s, v = _u(rng, 0.0, 1.0), _u(rng, 0.0, 0.12), _u(rng, 0.05, 0.95)
    else:  # painted / upholstered
        h, s, v = _u(rng, 0.0, 1.0), _u(rng, 0.45, 1.0), _u(rng, 0.35, 1.0)
    return tuple(min(max(c, 0.0), 1.0) for c in colorsys.hsv_to_rgb(h, s, v))  # type: ignore


def _streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent (shape, appearance) generators: adding an appearance factor later does
    not change the shapes of existing seeds, and vice versa."""
    ss_shape, ss_app = np.random.SeedSequence(int(seed)).spawn(2)
    return np.random.default_rng(ss_shape), np.random.default_rng(ss_app)


def sample_chair_params(seed: int, appearance_seed: int | None = None) -> ChairParams:
    """Draw a chair: discrete styles uniformly, proportions over wide ranges.

    Args:
        seed: decides the shape (and the appearance unless ``appearance_seed`` is given).
        appearance_seed: optional separate seed for colours / material, e.g. to render one
            shape in many appearances. ``appearance_seed=seed`` equals the default.
    """
    rng, app_rng = _streams(seed)
    if appearance_seed is not None:
        app_rng = _streams(appearance_seed)[1]
    # Every factor is drawn on every call, in a fixed order, so the stream stays aligned.
    seat_shape = _choice(rng, SEAT_SHAPES)
    base_type = _choice(rng, BASE_TYPES)
    leg_profile = _choice(rng, LEG_PROFILES)
    back_style = _choice(rng, BACK_STYLES)
    pedestal_foot = _choice(rng, PEDESTAL_FEET)
    arm_rests = bool(rng.random() < 0.5) and back_style != "none"
    stretchers = bool(rng.random() < 0.5)
    back_height = _u(rng, 0.18, 0.70)
    # stools get smaller seats so they do not read as small tables
    size = 0.72 if back_style == "none" else 1.0
    shape = dict(
        seat_shape=seat_shape,
        seat_width=size * _u(rng, 0.36, 0.64),
        seat_depth=size * _u(rng, 0.34, 0.60),
        seat_thickness=_u(rng, 0.015, 0.12),
        seat_height=_u(rng, 0.32, 0.80),
        seat_corner_radius=_u(rng, 0.15, 0.9),
        base_type=base_type,
        leg_profile=leg_profile,
        leg_thickness=_u(rng, 0.02, 0.07),
        leg_splay=math.radians(_u(rng, 0.0, 14.0)),
        leg_inset=_u(rng, 0.65, 0.95),
        leg_taper=_u(rng, 0.35, 0.8),
        stretchers=stretchers,
        stretcher_height=_u(rng, 0.12, 0.55),
        pedestal_foot=pedestal_foot,
        pedestal_column_radius=_u(rng, 0.02, 0.07),
        foot_radius=_u(rng, 0.16, 0.34),
        foot_thickness=_u(rng, 0.015, 0.05),
        star_arms=int(rng.integers(4, 7)),
        back_style=back_style,
        back_height=back_height,
        back_tilt=math.radians(_u(rng, 0.0, 24.0)),
        back_thickness=_u(rng, 0.015, 0.06),
        back_width_ratio=_u(rng, 0.6, 1.0),
        back_corner_radius=_u(rng, 0.0, 0.8),
        back_gap=_u(rng, 0.0, 0.45) * float(rng.random() < 0.4),  # most backs sit on the seat
        back_slats=int(rng.integers(2, 8)),
        back_rungs=int(rng.integers(2, 6)),
        arm_rests=arm_rests,
        arm_height=min(_u(rng, 0.14, 0.30), 0.8 * back_height),  # below the back's top
        arm_width=_u(rng, 0.03, 0.09),
    )
    seat_color = _sample_color(app_rng)
    other_back = _sample_color(app_rng)
    frame_color = _sample_color(app_rng)
    same_back = app_rng.random() < 0.5
    roughness = _u(app_rng, 0.15, 1.0)
    metal, dielectric = _u(app_rng, 0.7, 1.0), _u(app_rng, 0.0, 0.1)
    app = dict(
        seat_color=seat_color,
        frame_color=frame_color,
        back_color=seat_color if same_back else other_back,
        roughness=roughness,
        metallic=metal if app_rng.random() < 0.3 else dielectric,
    )
    return ChairParams(**shape, **app)


# --------------------------------------------------------------------------- chair geometry


@dataclasses.dataclass
class ChairPart:
    """One closed primitive of a chair, in the chair frame (metres, before normalisation).

    ``role`` is ``"seat"``, ``"frame"`` (legs, base, posts, arms, stretchers) or ``"back"``
    and decides its colour.
    """

    name: str
    role: str
    mesh: trimesh.Trimesh


class _Seat:
    """Seat outline queries shared by the base, back and arm builders."""

    def __init__(self, p: ChairParams) -> None:
        self.shape = p.seat_shape
        self.hw, self.hd = p.seat_width / 2, p.seat_depth / 2
        self.r = p.seat_corner_radius * min(self.hw, self.hd) if p.seat_shape == "rounded" else 0.0
        self.r = min(self.r, 0.98 * min(self.hw, self.hd))

    def outline(self) -> np.ndarray:
        if self.shape == "round":  # an ellipse when width != depth
            circle = regular_polygon(40, 1.0)
            return circle * np.array([self.hw, self.hd])
        return rounded_rectangle(self.hw, self.hd, self.r, n_arc=7)

    def half_depth_at(self, x: float) -> float:
        """y of the rear edge at lateral position x (front edge is its negative)."""
        x = min(abs(x), 0.999 * self.hw)
        if self.shape == "round":
            return self.hd * math.sqrt(1.0 - (x / self.hw) ** 2)
        if x <= self.hw - self.r:
            return self.hd
        return self.hd - self.r + math.sqrt(max(self.r**2 - (x - (self.hw - self.r)) ** 2, 0.0))

    def half_width_at(self, y: float) -> float:
        """x of the right edge at depth y."""
        y = min(abs(y), 0.999 * self.hd)
        if self.shape == "round":
            return self.hw * math.sqrt(1.0 - (y / self.hd) ** 2)
        if y <= self.hd - self.r:
            return self.hw
        return self.hw - self.r + math.sqrt(max(self.r**2 - (y - (self.hd - self.r)) ** 2, 0.0))

    def corner(self) -> np.ndarray:
        """The (+x, +y) corner of the outline: rectangle corner, arc mid-point, or ellipse
        point at 45 degrees."""
        if self.shape == "round":
            return np.array([self.hw, self.hd]) / math.sqrt(2.0)
        c = math.sqrt(0.5)
        return np.array([self.hw - self.r + self.r * c, self.hd - self.r + self.r * c])


def build_chair_parts(params: ChairParams) -> list[ChairPart]:
    """The closed primitives of a chair in the chair frame (see the module docstring)."""
    p = params
    seat = _Seat(p)
    parts: list[tuple[str, str, np.ndarray, np.ndarray]] = []

    def add(name: str, role: str, vf: tuple[np.ndarray, np.ndarray]) -> None:
        parts.append((name, role, vf[0], vf[1]))

    z_top = p.seat_height
    z_bot = p.seat_height - p.seat_thickness  # underside of the seat
    leg_h = z_bot
    bar_profile = "square" if p.leg_profile == "square" else "round"
    lt = p.leg_thickness
    add("seat", "seat", prism(seat.outline(), z_bot, z_top))

    # ---- base
    # legs reach into the seat by half its thickness, so the joint has no gap
    z_join = z_bot + 0.5 * p.seat_thickness
    lean = math.tan(p.leg_splay) * leg_h
    if p.base_type in ("four_legs", "three_legs", "sled"):
        if p.base_type == "three_legs":
            # one leg at the front, two at the back, on the seat's inscribed ellipse
            ang = np.radians([-90.0, 30.0, 150.0])
            tops = np.stack([seat.hw * np.cos(ang), seat.hd * np.sin(ang)], 1) * p.leg_inset
        else:
            c = seat.corner() * p.leg_inset - lt / 2
            c = np.maximum(c, lt)
            # order around the seat: front-right, back-right, back-left, front-left
            tops = np.array([[c[0], -c[1]], [c[0], c[1]], [-c[0], c[1]], [-c[0], -c[1]]])
        if p.base_type == "sled":
            outward = np.column_stack([np.sign(tops[:, 0]), np.zeros(len(tops))])
        else:
            outward = tops / np.linalg.norm(tops, axis=1, keepdims=True)
        bottoms = tops + outward * lean
        taper = p.leg_taper if p.leg_profile == "tapered" else 1.0
        profile = "round" if p.leg_profile == "tapered" else p.leg_profile
        for k, (b, t) in enumerate(zip(bottoms, tops)):
            add(f"leg_{k}", "frame", post([b[0], b[1], 0.0], [t[0], t[1], z_join], profile, lt, taper))
        if p.base_type == "sled":
            # floor runners join the front and back legs of each side, a little beyond them
            rs = max(lt * 0.8, 0.015)
            for k, (i, j) in enumerate(((0, 1), (3, 2))):
                ext = 0.15 * abs(bottoms[j, 1] - bottoms[i, 1])
                y0, y1 = bottoms[i, 1] - ext, bottoms[j, 1] + ext
                x = bottoms[i, 0]
                add(f"runner_{k}", "frame", bar([x, y0, rs / 2], [x, y1, rs / 2], bar_profile, rs))
        if p.stretchers:
            s = p.stretcher_height
            pts = bottoms + (tops - bottoms) * s
            zs = s * z_join
            ss = max(0.6 * lt, 0.012)
            n = len(pts)
            pairs = [(0, 3), (1, 2)] if p.base_type == "sled" else [(i, (i + 1) % n) for i in range(n)]
            for k, (i, j) in enumerate(pairs):
                add(f"stretcher_{k}", "frame",
                    bar([*pts[i], zs], [*pts[j], zs], bar_profile, ss))
    else:  # pedestal
        rc = p.pedestal_column_radius
        if p.pedestal_foot == "disc":
            foot_top = p.foot_thickness
            add("foot", "frame", prism(regular_polygon(40, p.foot_radius), 0.0, foot_top))
        else:
            arm = max(1.2 * rc, 0.03)
            caster_h = 0.05
            z_arm = caster_h + arm / 2
            foot_top = z_arm + arm / 2
            for k in range(p.star_arms):
                a = -np.pi / 2 + 2 * np.pi * k / p.star_arms
                tip = np.array([np.cos(a), np.sin(a)]) * p.foot_radius
                add(f"star_arm_{k}", "frame", bar([0, 0, z_arm], [*tip, z_arm], "square", arm, arm * 0.8))
                add(f"caster_{k}", "frame",
                    prism(regular_polygon(12, 0.022) + tip, 0.0, caster_h + arm * 0.3))
            add("hub", "frame", prism(regular_polygon(20, 1.6 * rc), caster_h, foot_top + 0.02))
        add("column", "frame", prism(regular_polygon(20, rc), foot_top - 0.01, z_join))
        plate = min(2.5 * rc, 0.9 * min(seat.hw, seat.hd))
        add("plate", "frame", prism(regular_polygon(20, plate), z_bot - 0.02, z_join))

    # ---- back: built upright in a local frame (x, y, z above the seat top), then hinged
    # about the x axis at the rear edge of the seat top so its top leans towards +y.
    if p.back_style != "none":
        factor = 0.8 if p.seat_shape == "round" else 1.0  # keep the back over a round seat
        bw = p.seat_width * p.back_width_ratio * factor
        ps = float(np.clip(lt, 0.02, 0.05))  # post size
        depth = p.back_thickness if p.back_style == "solid" else max(ps, p.back_thickness)
        y_back = seat.half_depth_at(bw / 2) - depth / 2
        bh = p.back_height
        back: list[tuple[str, str, np.ndarray, np.ndarray]] = []

        def add_back(name: str, role: str, vf: tuple[np.ndarray, np.ndarray]) -> None:
            back.append((name, role, vf[0], vf[1]))

        # posts start inside the seat so the hinge keeps them attached
        z_post0 = -0.5 * p.seat_thickness
        xp = bw / 2 - ps / 2
        if p.back_style == "solid":
            z0 = p.back_gap * bh
            rr = p.back_corner_radius * min(bw / 2, (bh - z0) / 2)
            panel = rounded_rectangle(bw / 2, (bh - z0) / 2, rr, n_arc=6)
            v, f = prism(panel, -depth / 2, depth / 2)
            # prism (a, b, c) -> (a, -c, b + mid): a rotation, the panel stands in the xz plane
            rot = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
            add_back("back_panel", "back", (affine(v, rot, [0.0, 0.0, (bh + z0) / 2]), f))
            if z0 > 0.02:  # a floating panel needs posts down to the seat
                for k, x in enumerate((-xp, xp)):
                    add_back(f"back_post_{k}", "frame",
                             post([x, 0, z_post0], [x, 0, z0 + 0.5 * (bh - z0)], bar_profile, ps))
        else:
            for k, x in enumerate((-xp, xp)):
                add_back(f"back_post_{k}", "frame", post([x, 0, z_post0], [x, 0, bh], bar_profile, ps))
            inner = bw - 2 * ps
            if p.back_style == "slatted":
                rail = float(np.clip(0.18 * bh, 0.03, 0.09))
                add_back("back_rail", "back", bar([-xp, 0, bh - rail / 2], [xp, 0, bh - rail / 2],
                                                    "square", 0.8 * depth, rail))
                n = p.back_slats
                w = min(inner / (2 * n), 0.08)
                for k in range(n):
                    x = -inner / 2 + inner * (k + 0.5) / n
                    v, f = prism(rectangle(w / 2, 0.3 * depth), 0.0, bh - rail / 2)
                    add_back(f"back_slat_{k}", "back", (v + np.array([x, 0.0, 0.0]), f))
            else:  # ladder
                n = p.back_rungs
                rung = float(np.clip(bh / (2.5 * n), 0.02, 0.08))
                z_lo = 0.3 * bh + rung / 2
                for k in range(n):
                    z = bh - rung / 2 - (bh - rung / 2 - z_lo) * k / max(n - 1, 1)
                    add_back(f"back_rung_{k}", "back",
                             bar([-xp, 0, z], [xp, 0, z], "square", 0.6 * depth, rung))
        c, s = math.cos(p.back_tilt), math.sin(p.back_tilt)
        hinge = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])  # +z tilts to +y
        for name, role, v, f in back:
            parts.append((name, role, affine(v, hinge, [0.0, y_back, z_top]), f))

        # ---- arms: a rest on two supports each side, from near the front to the back
        if p.arm_rests:
            aw = p.arm_width
            at = float(np.clip(0.5 * aw, 0.02, 0.04))  # rest thickness
            z_arm = z_top + p.arm_height
            y_rear = y_back + math.tan(p.back_tilt) * p.arm_height  # back plane at arm height
            y_front = -0.65 * seat.hd
            ss = float(np.clip(0.7 * aw, 0.02, 0.05))
            for side, sign in (("right", 1.0), ("left", -1.0)):
                x = sign * (seat.half_width_at(y_front) - ss / 2)
                add(f"arm_rest_{side}", "frame",
                    bar([x, y_front - 0.1 * seat.hd, z_arm - at / 2], [x, y_rear, z_arm - at / 2],
                         "square", aw, at))
                for k, y in enumerate((y_front, 0.5 * (y_front + y_back))):
                    xs = sign * (min(seat.half_width_at(y), abs(x) + ss / 2) - ss / 2)
                    add(f"arm_support_{side}_{k}", "frame",
                        post([xs, y, z_join], [x, y, z_arm - at / 2], bar_profile, ss))

    colors = {"seat": p.seat_color, "frame": p.frame_color, "back": p.back_color}
    out = []
    for name, role, v, f in parts:
        rgba = np.array([*colors[role], 1.0]) * 255.0
        mesh = trimesh.Trimesh(
            vertices=v, faces=f, process=False,
            vertex_colors=np.tile(np.round(rgba).astype(np.uint8), (len(v), 1)),
        )
        out.append(ChairPart(name=name, role=role, mesh=mesh))
    return out


def build_chair_mesh(params: ChairParams, normalise: bool = True) -> trimesh.Trimesh:
    """Concatenate the parts into one vertex-coloured mesh, normalised into [-1, 1]^3.

    Returns a ``Trimesh`` whose parts stay separate closed components (no vertices merged).
    ``metadata``: ``chair_params`` (dict), ``normalisation`` (``MeshNormalisation.to_dict()``,
    chair frame -> normalised; absent when ``normalise=False``), ``pbr`` (roughness, metallic),
    ``part_names`` (list) and ``face_part`` ``(F,)`` int index into ``part_names``.
    """
    parts = build_chair_parts(params)
    offsets = np.cumsum([0] + [len(q.mesh.vertices) for q in parts])
    vertices = np.concatenate([q.mesh.vertices for q in parts])
    faces = np.concatenate([q.mesh.faces + o for q, o in zip(parts, offsets[:-1])])
    colors = np.concatenate([q.mesh.visual.vertex_colors for q in parts])
    face_part = np.concatenate([np.full(len(q.mesh.faces), k) for k, q in enumerate(parts)])
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_colors=colors, process=False)
    mesh.metadata.update(
        chair_params=params.to_dict(),
        pbr={"roughness": params.roughness, "metallic": params.metallic},
        part_names=[q.name for q in parts],
        face_part=face_part,
    )
    if normalise:
        mesh, norm = normalise_mesh(mesh, mode="cube")
        mesh.metadata["normalisation"] = norm.to_dict()
    return mesh


def procedural_chair(seed: int, appearance_seed: int | None = None) -> tuple[trimesh.Trimesh, ChairParams]:
    """``(normalised mesh, params)`` for a seed; see :func:`sample_chair_params`."""
    params = sample_chair_params(seed, appearance_seed=appearance_seed)
    return build_chair_mesh(params), params
