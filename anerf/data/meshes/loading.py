"""Loading and normalising triangle meshes.

`load_mesh` reads anything trimesh reads (OBJ, OFF, PLY, STL, GLB/GLTF, a ``.zip`` holding
one of those) and always returns ONE :class:`trimesh.Trimesh`: scenes are flattened with
their node transforms applied. Visuals are kept where the file has them (UV textures, vertex
or face colours); parts with no colour get a uniform light-grey vertex colour
(:data:`DEFAULT_COLOR`), so every returned mesh renders the same way.

Axes: the file's axes are kept by default. Many OBJ / ShapeNet meshes are y-up while the
project's object frame is z-up (see docs/architecture.md); pass ``up_axis="y"`` or call
:func:`rotate_y_up_to_z_up` to convert (+90 degrees about x, so +y becomes +z and +z
becomes -y: a ShapeNet chair facing +z ends up facing -y, the project's chair front).

`normalise_mesh` maps a mesh into the canonical cube [-1, 1]^3 with an invertible,
serialisable :class:`MeshNormalisation` (normalised = (p - center) * scale).
"""

from __future__ import annotations

import dataclasses
import os
import posixpath
import warnings
import zipfile
from pathlib import Path
from typing import Any, Literal

import numpy as np
import trimesh
from trimesh.visual import ColorVisuals, TextureVisuals
from trimesh.visual.color import color_to_uv
from trimesh.visual.material import PBRMaterial

__all__ = [
    "DEFAULT_COLOR",
    "MeshError",
    "MeshNormalisation",
    "load_mesh",
    "normalise_mesh",
    "rotate_y_up_to_z_up",
    "Y_UP_TO_Z_UP",
]

#: RGBA (uint8) given to meshes or parts without any colour or texture.
DEFAULT_COLOR: tuple[int, int, int, int] = (200, 200, 200, 255)

#: 4x4 rotation by +90 degrees about x: (x, y, z) -> (x, -z, y), so +y (up) becomes +z.
Y_UP_TO_Z_UP: np.ndarray = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


class MeshError(ValueError):
    """A mesh file is missing, unreadable, empty or degenerate. The message names the file."""


# --------------------------------------------------------------------------- loading


def load_mesh(
    path: str | os.PathLike[str],
    *,
    up_axis: Literal["z", "y"] = "z",
    process: bool = True,
) -> trimesh.Trimesh:
    """Load a mesh file into a single triangle mesh.

    Args:
        path: a file trimesh can read (``.obj .off .ply .stl .glb .gltf``, ...), or a ``.zip``
            archive holding one such mesh (with its material / texture files).
        up_axis: which axis is "up" in the file. ``"z"`` (default) keeps the file's axes;
            ``"y"`` rotates +90 degrees about x so the mesh becomes z-up
            (:func:`rotate_y_up_to_z_up`).
        process: let trimesh merge duplicate vertices after loading (its default). Face
            count and order are kept either way; vertex counts may differ from the file.

    Returns:
        One ``Trimesh`` with V vertices ``(V, 3)`` float64 and F faces ``(F, 3)``; scene node
        transforms are baked in. ``visual`` is a ``TextureVisuals`` when the file has a
        UV-mapped image texture, otherwise ``ColorVisuals`` (the file's vertex / face
        colours, else a uniform :data:`DEFAULT_COLOR` vertex colour). Note: face colours are
        kept as face colours; pyrender needs ``smooth=False`` for those.
        ``metadata["file_path"]`` holds the resolved path.

    Raises:
        MeshError: the file is missing or unreadable, has no faces, or is degenerate
            (non-finite vertices or all vertices in one point).

    Warns:
        UserWarning: an OBJ references a material library (``mtllib``) or texture image that
            does not exist; the mesh still loads, in the material's colour where a texture is missing
            and the default colour where a whole MTL is.
    """
    if up_axis not in ("z", "y"):
        raise ValueError(f"up_axis must be 'z' or 'y', got {up_axis!r}")
    p = Path(path).expanduser()
    name = str(p)
    if not p.is_file():
        raise MeshError(f"{name}: mesh file not found")
    if p.stat().st_size == 0:
        raise MeshError(f"{name}: mesh file is empty (0 bytes)")
    kind = _not_a_mesh(p)
    if kind is not None:
        raise MeshError(f"{name}: not a mesh file, the content is {kind} (renamed?)")

    # Warn ourselves: trimesh only logs missing materials at debug level.
    try:
        missing_assets = _missing_obj_assets(p)
    except (OSError, zipfile.BadZipFile, KeyError):
        missing_assets = []  # unreadable: trimesh below reports it
    for kind, what in dict.fromkeys(missing_assets):  # once each, in order
        # a missing texture leaves its material's own colour; a missing MTL leaves no colour at all
        fallback = "using the material's colour" if kind == "texture" else "using default colours"
        warnings.warn(f"{name}: {what}; {fallback}", UserWarning, stacklevel=2)

    try:
        # process=False so we see the raw vertices (trimesh would silently drop NaN faces).
        loaded = trimesh.load(str(p), force="scene", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt input
        raise MeshError(f"{name}: could not read mesh ({type(exc).__name__}: {exc})") from exc

    parts = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if not parts:
        raise MeshError(f"{name}: file contains no triangle faces (empty or not a mesh)")
    for part in parts:
        v = np.asarray(part.vertices)
        if not np.all(np.isfinite(v)):
            raise MeshError(f"{name}: mesh has non-finite (NaN/inf) vertex coordinates")
        if int(np.max(part.faces)) >= len(v) or int(np.min(part.faces)) < 0:
            raise MeshError(f"{name}: face indices out of range")

    mesh = _flatten(parts, materials_missing=any(k == "mtl" for k, _ in missing_assets))
    # Degeneracy is judged on the vertices faces actually use.
    used = np.asarray(mesh.vertices)[np.unique(mesh.faces)]
    extent = float(np.max(np.ptp(used, axis=0)))
    if not extent > 0.0:
        raise MeshError(f"{name}: degenerate mesh (zero-extent bounding box)")
    if not float(mesh.area) > 1e-12 * extent**2:  # collinear or repeated vertices: nothing to render
        raise MeshError(f"{name}: degenerate mesh (every face has zero area: no surface to render)")
    if process:
        mesh.process(validate=False)  # merges duplicate vertices; keeps faces
    if up_axis == "y":
        mesh.apply_transform(Y_UP_TO_Z_UP)
    mesh.metadata["file_path"] = str(p.resolve())
    return mesh


#: leading bytes of common non-mesh files (a picture renamed .stl would send trimesh down its text
#: decoding path, which ends in an unrelated ModuleNotFoundError)
_FOREIGN_MAGIC = ((b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
                  (b"GIF87a", "a GIF image"), (b"GIF89a", "a GIF image"), (b"II*\x00", "a TIFF image"),
                  (b"MM\x00*", "a TIFF image"), (b"v/1\x01", "an OpenEXR image"), (b"%PDF-", "a PDF document"),
                  (b"\x93NUMPY", "a NumPy array"))


def _not_a_mesh(path: Path) -> str | None:
    """What the file is when its first bytes show a known non-mesh format, else ``None``."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError:
        return None  # trimesh reports it
    for magic, kind in _FOREIGN_MAGIC:
        if head.startswith(magic):
            return kind
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "a WebP image"
    return None


def rotate_y_up_to_z_up(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Return a copy of a y-up mesh rotated +90 degrees about x so it is z-up.

    (x, y, z) -> (x, -z, y): +y becomes +z (up) and +z becomes -y, so a y-up model facing +z
    (ShapeNet's convention) faces -y afterwards. The input is not modified.
    """
    out = mesh.copy()
    out.apply_transform(Y_UP_TO_Z_UP)
    return out


def _missing_obj_assets(path: Path) -> list[tuple[str, str]]:
    """``(kind, message)`` for each material library (kind ``"mtl"``) or texture image (kind
    ``"texture"``) that an OBJ, plain or inside a zip, references but lacks."""
    suffix = path.suffix.lower()
    if suffix == ".obj":
        text = _read_text(path.read_bytes())
        base = path.parent

        def exists(rel: str) -> bool:
            return (base / rel).is_file()

        def read(rel: str) -> str:
            return _read_text((base / rel).read_bytes())

        return _check_obj_text(text, exists, read)
    if suffix == ".zip" and zipfile.is_zipfile(path):
        out: list[tuple[str, str]] = []
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            for member in names:
                if not member.lower().endswith(".obj"):
                    continue
                base = posixpath.dirname(member)

                def exists(rel: str, base: str = base) -> bool:
                    return posixpath.normpath(posixpath.join(base, rel)) in names

                def read(rel: str, base: str = base) -> str:
                    return _read_text(zf.read(posixpath.normpath(posixpath.join(base, rel))))

                out += _check_obj_text(_read_text(zf.read(member)), exists, read)
        return out
    return []


def _read_text(data: bytes) -> str:
    return data.decode("utf-8", errors="replace")


def _directive_values(text: str, key: str) -> list[str]:
    """Values of every ``key value...`` line (the rest of the line: names may hold spaces)."""
    out = []
    for line in text.splitlines():
        parts = line.strip().split(None, 1)
        if len(parts) == 2 and parts[0] == key:
            out.append(parts[1].strip())
    return out


def _resolve_name(value: str, exists) -> str | None:
    """The referenced file name that exists: the whole value, else its tokens (mtllib a.mtl b.mtl)."""
    for cand in [value, *value.split()]:
        cand = cand.replace("\\", "/")
        if exists(cand):
            return cand
    return None


def _check_obj_text(text: str, exists, read) -> list[tuple[str, str]]:
    problems = []
    for lib in _directive_values(text, "mtllib"):
        found = _resolve_name(lib, exists)
        if found is None:
            problems.append(("mtl", f"material library {lib!r} not found"))
            continue
        try:
            mtl = read(found)
        except OSError:
            continue
        mtl_dir = posixpath.dirname(found)
        for key in ("map_Kd", "map_Ka"):
            for tex in _directive_values(mtl, key):
                # map_Kd may carry options (-s 1 1 1 name); the file name is the tail.
                tail = tex.split()[-1] if tex.startswith("-") else tex
                if _resolve_name(posixpath.join(mtl_dir, tail), exists) is None:
                    problems.append(("texture", f"texture image {tail!r} (from {found!r}) not found"))
    return problems


# --------------------------------------------------------------------------- visuals


def _texture_image(visual: Any):
    """The PIL image of a TextureVisuals' material (Simple or PBR), or None."""
    mat = getattr(visual, "material", None)
    if mat is None:
        return None
    img = getattr(mat, "image", None)
    if img is None:
        img = getattr(mat, "baseColorTexture", None)
    return img


def _is_uniform_image(img) -> bool:
    ext = img.getextrema()
    if not isinstance(ext[0], tuple):  # single-band image
        ext = (ext,)
    return all(lo == hi for lo, hi in ext)


def _classify(part: trimesh.Trimesh) -> tuple[str, np.ndarray | None]:
    """('texture', None) for a real UV texture, ('color', None) for file colours,
    ('uniform', rgba) for a single material colour, ('none', None) for no colour."""
    vis = part.visual
    if isinstance(vis, TextureVisuals):
        uv = vis.uv
        img = _texture_image(vis)
        has_uv = uv is not None and len(uv) == len(part.vertices)
        if has_uv and img is not None and not _is_uniform_image(img):
            return "texture", None
        mat = getattr(vis, "material", None)
        if mat is not None:
            return "uniform", np.asarray(mat.main_color, dtype=np.uint8)
        return "none", None
    if isinstance(vis, ColorVisuals) and vis.defined:
        return "color", None
    return "none", None


def _uniform_vertex_colors(part: trimesh.Trimesh, rgba) -> trimesh.Trimesh:
    part.visual = ColorVisuals(
        mesh=part, vertex_colors=np.tile(np.asarray(rgba, np.uint8), (len(part.vertices), 1))
    )
    return part


def _flatten(parts: list[trimesh.Trimesh], materials_missing: bool) -> trimesh.Trimesh:
    """Concatenate scene parts (transforms already baked) into one mesh with one visual."""
    kinds = []
    for part in parts:
        kind, rgba = _classify(part)
        if kind == "uniform" and materials_missing:
            # trimesh's placeholder for an unresolved material, not a colour the file chose
            kind, rgba = "none", None
        if kind == "none":
            kind, rgba = "uniform", np.asarray(DEFAULT_COLOR, np.uint8)
        if kind == "uniform":
            _uniform_vertex_colors(part, rgba)
            kind = "color"
        kinds.append(kind)

    if len(parts) == 1:
        return parts[0]
    if "texture" not in kinds:
        # one colour kind for all: keep face colours only if every part has them
        if any(p.visual.kind != "face" for p in parts):
            for p in parts:
                if p.visual.kind == "face":
                    p.visual = ColorVisuals(mesh=p, vertex_colors=p.visual.vertex_colors)
    else:
        # Textures present: everything becomes a texture so trimesh packs one atlas.
        # Its packer (trimesh 4.x-5.2) crashes on a mix of Simple and PBR materials and
        # garbles colours when packing PBR ones, so pack base-colour SimpleMaterials only
        # (metallic-roughness maps are dropped in this multi-material case).
        for p in parts:
            if p.visual.kind != "texture":
                mat, uv = color_to_uv(vertex_colors=p.visual.vertex_colors)
                p.visual = TextureVisuals(uv=uv, material=mat)
            elif isinstance(p.visual.material, PBRMaterial):
                p.visual.material = p.visual.material.to_simple()
    mesh = trimesh.util.concatenate(parts)
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshError("scene parts could not be concatenated into one mesh")
    return mesh


# --------------------------------------------------------------------------- normalisation


@dataclasses.dataclass(frozen=True, eq=False)
class MeshNormalisation:
    """Similarity transform into the canonical frame: ``normalised = (p - center) * scale``.

    Attributes:
        center: ``(3,)`` float64 point mapped to the origin (original units).
        scale: uniform factor applied after centring (> 0).
        mode: how it was computed (``"cube"`` or ``"sphere"``); informative only.
    """

    center: np.ndarray
    scale: float
    mode: str = "cube"

    def __post_init__(self) -> None:
        center = np.asarray(self.center, dtype=np.float64).reshape(3)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "scale", float(self.scale))
        if not (np.isfinite(self.scale) and self.scale > 0 and np.all(np.isfinite(center))):
            raise ValueError(f"invalid normalisation: center={center}, scale={self.scale}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MeshNormalisation):
            return NotImplemented
        return (
            np.array_equal(self.center, other.center)
            and self.scale == other.scale
            and self.mode == other.mode
        )

    __hash__ = None  # type: ignore[assignment]  # the centre is an array

    def apply(self, points):
        """Original -> normalised. ``points``: ``(..., 3)`` numpy array or torch tensor."""
        return (points - self._center_like(points)) * self.scale

    def invert(self, points):
        """Normalised -> original. ``points``: ``(..., 3)`` numpy array or torch tensor."""
        return points / self.scale + self._center_like(points)

    def matrix(self) -> np.ndarray:
        """``(4, 4)`` homogeneous matrix of :meth:`apply` (e.g. for camera poses)."""
        m = np.eye(4)
        m[:3, :3] *= self.scale
        m[:3, 3] = -self.center * self.scale
        return m

    def inverse_matrix(self) -> np.ndarray:
        """``(4, 4)`` homogeneous matrix of :meth:`invert`."""
        m = np.eye(4)
        m[:3, :3] /= self.scale
        m[:3, 3] = self.center
        return m

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (floats round-trip exactly through ``json``)."""
        return {"center": [float(c) for c in self.center], "scale": self.scale, "mode": self.mode}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MeshNormalisation:
        return cls(center=np.asarray(d["center"], dtype=np.float64), scale=float(d["scale"]),
                   mode=str(d.get("mode", "cube")))

    def _center_like(self, points):
        if type(points).__module__.startswith("torch"):
            return points.new_tensor(self.center)
        return self.center


def normalise_mesh(
    mesh: trimesh.Trimesh,
    mode: Literal["cube", "sphere"] = "cube",
    padding: float = 0.0,
) -> tuple[trimesh.Trimesh, MeshNormalisation]:
    """Centre and uniformly scale a mesh into [-1, 1]^3; the input is not modified.

    The centre is the bounding-box centre in both modes.

    * ``"cube"``: the largest bounding-box half-extent becomes ``1 - padding``.
    * ``"sphere"``: the largest vertex distance from the centre becomes ``1 - padding``
      (so the mesh fits the unit ball, hence also the cube).

    Args:
        mesh: any mesh with at least two distinct vertices.
        mode: ``"cube"`` or ``"sphere"``.
        padding: margin in normalised units, ``0 <= padding < 1``.

    Returns:
        ``(normalised_copy, transform)`` with ``normalised = (p - center) * scale``.
    """
    if mode not in ("cube", "sphere"):
        raise ValueError(f"mode must be 'cube' or 'sphere', got {mode!r}")
    if not 0.0 <= padding < 1.0:
        raise ValueError(f"padding must be in [0, 1), got {padding}")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    center = (lo + hi) / 2.0
    if mode == "cube":
        radius = float(np.max(hi - lo)) / 2.0
    else:
        radius = float(np.sqrt(np.max(np.sum((v - center) ** 2, axis=1))))
    if not (np.isfinite(radius) and radius > 0):
        raise MeshError("cannot normalise a degenerate mesh (zero extent)")
    norm = MeshNormalisation(center=center, scale=(1.0 - padding) / radius, mode=mode)
    out = mesh.copy()
    out.apply_transform(norm.matrix())
    return out, norm
