"""Import real mesh libraries into the chair frame: one GLB per object, ``index.json``, ``CREDITS.md``.

Sources (:func:`find_import_items`): Sweet Home 3D ``.sh3f`` libraries (and the application's jar),
ShapeNet-style trees (``<id>/models/model_normalized.obj``), folders of mesh files (what
:func:`~anerf.data.meshes.loading.load_mesh` reads) and zips of these, folders searched recursively.

The frame written (the procedural chairs' frame before their normalisation): **z up, metres, the
floor at z = 0 (the lowest vertex), the bounding box centred in x and y, the front towards -y.**

* Orientation, first rule that applies: ``--up`` (the file axis that points up) when given; else
  the source's convention: Sweet Home 3D and ShapeNet models and glTF files are y up with the
  front towards +z (rotated +90 degrees about x: +y -> +z, +z -> -y), OFF (ModelNet) and the other
  formats are taken as z up (axes kept). A Sweet Home 3D entry's ``modelRotation`` is applied
  before anything else, as the application does.
* Size, one rule for the whole import: every object is written in metres. A Sweet Home 3D entry
  is scaled per axis to its catalogue width x depth x height (centimetres, x 0.01), as the
  application shows it; other files are file units x ``--unit`` (metres per unit, default 1: glTF's
  unit is the metre).

Each object records the 4x4 transform applied (file coordinates -> written coordinates) in
``index.json``. Bad input (a library without a catalogue, an entry whose model is missing, a
mesh with no faces or NaN vertices) is named, skipped and counted; the import goes on.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import trimesh

from anerf.data.meshes.loading import MeshError, load_mesh
from anerf.data.meshes.sweethome3d import (
    CatalogueEntry,
    CatalogueError,
    EntryError,
    FurnitureCatalogue,
    builtin_materials,
    entry_model_files,
    find_catalogue_member,
    read_catalogue,
)
from anerf.io import atomic_write_bytes, atomic_write_json

__all__ = [
    "IMPORT_KIND",
    "NOT_SEAT_PATTERN",
    "SEAT_PATTERN",
    "UNITS",
    "UP_AXES",
    "ImportItem",
    "ImportSettings",
    "check_import_folder",
    "credits_markdown",
    "find_import_items",
    "import_meshes",
    "is_cc_by",
    "orientation_matrix",
    "read_import_credits",
    "select_entries",
    "unit_metres",
]

#: ``index.json``'s ``kind``: marks a folder as an import's output (a rerun may replace it)
IMPORT_KIND = "anerf-import-meshes"
IMPORT_VERSION = 1

#: default selection of catalogue entries: seats (matched over ``name | tags | category``, any case) ...
SEAT_PATTERN = r"\b(chairs?|armchairs?|stools?|seats?)\b"
#: ... that are not sofas, benches or cars (Sweet Home 3D tags sofas "Seat"; "Seat Leon" is a car)
NOT_SEAT_PATTERN = r"\b(sofas?|couch(es)?|futons?|benche?s?|settees?|cars?|vehicles?)\b"

#: ``--unit`` names -> metres per file unit
UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}

#: file axis that points up -> the rotation (3x3) taking it to +z. "y" is +90 deg about x (+z -> -y,
#: so a y-up model facing +z faces -y, the chair front); "-y" the opposite; "x" / "-x" turn about y.
UP_AXES: dict[str, np.ndarray] = {
    "z": np.eye(3),
    "-z": np.diag([1.0, -1.0, -1.0]),
    "y": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
    "-y": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),
    "x": np.array([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]),
    "-x": np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]),
}

#: formats taken as y up when no ``--up`` is given (glTF's convention); everything else z up
_Y_UP_SUFFIXES = (".glb", ".gltf")
_MESH_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf")
_LIBRARY_SUFFIXES = (".sh3f", ".jar")
_SHAPENET_MODEL = ("models", "model_normalized.obj")


def orientation_matrix(up: str) -> np.ndarray:
    """``(3, 3)`` rotation taking the file axis ``up`` (``x y z -x -y -z``) to +z."""
    if up not in UP_AXES:
        raise ValueError(f"--up must be one of {', '.join(UP_AXES)}, got {up!r}")
    return UP_AXES[up].copy()


def unit_metres(unit: str | float) -> float:
    """Metres per file unit of a ``--unit`` value: a name of :data:`UNITS` or a positive number."""
    if isinstance(unit, str) and unit in UNITS:
        return UNITS[unit]
    try:
        value = float(unit)
    except (TypeError, ValueError):
        raise ValueError(f"--unit must be one of {', '.join(UNITS)} or metres per unit (a number), got {unit!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"--unit must be positive, got {unit!r}")
    return value


def is_cc_by(licence: str) -> bool:
    """Whether a licence text asks for attribution (Creative Commons Attribution / CC-BY)."""
    return bool(re.search(r"attribution|\bcc[- ]?by\b", licence, re.IGNORECASE))


@dataclasses.dataclass(frozen=True)
class ImportSettings:
    """What to take and how to orient it.

    Attributes:
        match: regex over a catalogue entry's ``name | tags | category`` (other files: their path
            relative to the source); ``None``: :data:`SEAT_PATTERN` for catalogues, everything else.
        exclude: regex that drops a matched entry; ``None``: :data:`NOT_SEAT_PATTERN` with the
            default ``match``, nothing with a given one; ``""``: nothing.
        up: the file axis pointing up for every source (overrides the formats' conventions).
        unit: metres per file unit of files without a catalogue (a :data:`UNITS` name or a number).
    """

    match: str | None = None
    exclude: str | None = None
    up: str | None = None
    unit: str | float = "m"

    def validate(self) -> None:
        for name in ("match", "exclude"):
            pattern = getattr(self, name)
            if pattern:
                try:
                    re.compile(pattern)
                except re.error as exc:
                    raise ValueError(f"--{name} {pattern!r} is not a regular expression: {exc}") from None
        if self.up is not None:
            orientation_matrix(self.up)
        unit_metres(self.unit)

    def catalogue_patterns(self) -> tuple[re.Pattern, re.Pattern | None]:
        match = re.compile(self.match if self.match is not None else SEAT_PATTERN, re.IGNORECASE)
        exclude = self.exclude if self.exclude is not None else (NOT_SEAT_PATTERN if self.match is None else "")
        return match, (re.compile(exclude, re.IGNORECASE) if exclude else None)


def select_entries(entries: list[CatalogueEntry] | tuple[CatalogueEntry, ...], settings: ImportSettings
                   ) -> tuple[list[CatalogueEntry], list[CatalogueEntry]]:
    """``(taken, skipped)``: entries whose ``search_text`` matches and is not excluded, the others."""
    match, exclude = settings.catalogue_patterns()
    taken, skipped = [], []
    for e in entries:
        text = e.search_text
        ok = match.search(text) is not None and (exclude is None or exclude.search(text) is None)
        (taken if ok else skipped).append(e)
    return taken, skipped


# --------------------------------------------------------------------------- what to import


@dataclasses.dataclass
class ImportItem:
    """One object to import.

    Attributes:
        id: the output file's stem (unique in the import, filesystem-safe).
        name: a human name (the catalogue's, else the file's).
        source: the file given or found (a library, a mesh file, a zip).
        kind: ``"sweethome3d"``, ``"shapenet"`` or ``"mesh"``.
        up: the file axis pointing up; ``unit``: metres per file unit (``None`` for catalogue entries).
        entry, catalogue: the Sweet Home 3D entry and its library (catalogue sources only).
        member: the model's path inside the source archive, if any.
        mesh_path: the mesh file on disk (set for files; extracted on demand for archives).
    """

    id: str
    name: str
    source: Path
    kind: str
    up: str
    unit: float | None
    entry: CatalogueEntry | None = None
    catalogue: FurnitureCatalogue | None = None
    member: str | None = None
    mesh_path: Path | None = None


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_.") or "object"


@dataclasses.dataclass
class _Found:
    items: list[ImportItem] = dataclasses.field(default_factory=list)
    skipped: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    failed: list[dict[str, Any]] = dataclasses.field(default_factory=list)


def _library_items(path: Path, settings: ImportSettings, found: _Found) -> None:
    try:
        catalogue = read_catalogue(path)
    except CatalogueError as exc:
        found.failed.append({"source": str(path), "error": str(exc)})
        return
    taken, skipped = select_entries(catalogue.entries, settings)
    prefix = _safe(path.stem)
    for e in skipped:
        found.skipped.append({"source": str(path), "entry": e.index, "catalogue_id": e.id, "name": e.search_text})
    for e in taken:
        found.items.append(ImportItem(
            id=f"{prefix}__{_safe(e.id.rpartition('#')[2] or str(e.index))}", name=e.name, source=path,
            kind="sweethome3d", up=settings.up or "y", unit=None, entry=e, catalogue=catalogue, member=e.model))


def _file_item(path: Path, rel: str, settings: ImportSettings, found: _Found, origin: Path, prefix: str) -> None:
    if settings.match is not None and re.search(settings.match, rel, re.IGNORECASE) is None:
        found.skipped.append({"source": str(origin), "name": rel})
        return
    parts = Path(rel).parts
    shapenet = parts[-2:] == _SHAPENET_MODEL and len(parts) >= 3
    if shapenet:
        stem, kind, up = "__".join(parts[:-2]), "shapenet", "y"
    else:
        stem = str(Path(rel).with_suffix("")).replace("/", "__")
        kind, up = "mesh", ("y" if path.suffix.lower() in _Y_UP_SUFFIXES else "z")
    found.items.append(ImportItem(
        id=_safe(f"{prefix}__{stem}" if prefix else stem), name=Path(stem).name if not shapenet else parts[-3],
        source=origin, kind=kind, up=settings.up or up, unit=unit_metres(settings.unit),
        member=rel if origin != path else None, mesh_path=path))


def _folder_items(folder: Path, settings: ImportSettings, found: _Found, origin: Path, prefix: str,
                  scratch: Path) -> None:
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    shapenet_roots = {p.parents[1] for p in files if p.parts[-2:] == _SHAPENET_MODEL}
    for p in files:
        suffix = p.suffix.lower()
        if suffix in _LIBRARY_SUFFIXES or suffix == ".zip":
            _source_items(p, settings, found, scratch)
        elif suffix in _MESH_SUFFIXES:
            inside = next((r for r in shapenet_roots if r in p.parents), None)
            if inside is not None and p.parts[-2:] != _SHAPENET_MODEL:
                continue  # a ShapeNet object's other files (its MTL, textures, other models)
            _file_item(p, p.relative_to(folder).as_posix(), settings, found,
                       origin if origin != folder else p, prefix)


def _source_items(path: Path, settings: ImportSettings, found: _Found, scratch: Path) -> None:
    suffix = path.suffix.lower()
    if path.is_dir():
        _folder_items(path, settings, found, path, "", scratch)
    elif not path.is_file():
        found.failed.append({"source": str(path), "error": f"{path}: no such file or folder"})
    elif suffix in _LIBRARY_SUFFIXES:
        _library_items(path, settings, found)
    elif suffix == ".zip":
        if not zipfile.is_zipfile(path):
            found.failed.append({"source": str(path), "error": f"{path}: not a zip archive"})
            return
        with zipfile.ZipFile(path) as zf:
            if find_catalogue_member(zf.namelist()) is not None:
                _library_items(path, settings, found)
                return
            # a zip of mesh files: read out once, its objects named after the zip
            dest = Path(tempfile.mkdtemp(prefix=_safe(path.stem) + "_", dir=scratch))
            for info in zf.infolist():
                target = (dest / info.filename).resolve()
                if dest.resolve() in target.parents and not info.is_dir():
                    target.parent.mkdir(parents=True, exist_ok=True)
                    target.write_bytes(zf.read(info))
        _folder_items(dest, settings, found, path, _safe(path.stem), scratch)
    elif suffix in _MESH_SUFFIXES:
        _file_item(path, path.name, settings, found, path, "")
    else:
        found.failed.append({"source": str(path), "error": f"{path}: not a mesh file, library, zip or folder"})


def find_import_items(sources: list[Path], settings: ImportSettings, scratch: Path
                      ) -> tuple[list[ImportItem], list[dict[str, Any]], list[dict[str, Any]]]:
    """``(items, skipped, failed)`` of the sources; zips of meshes are read out under ``scratch``.

    Ids are unique: a repeated id gets ``_2``, ``_3``, ...
    """
    settings.validate()
    found = _Found()
    for src in sources:
        _source_items(Path(src), settings, found, Path(scratch))
    seen: dict[str, int] = {}
    for item in found.items:
        k = seen.get(item.id, 0) + 1
        seen[item.id] = k
        if k > 1:
            item.id = f"{item.id}_{k}"
    return found.items, found.skipped, found.failed


# --------------------------------------------------------------------------- one object


def _transform(mesh: trimesh.Trimesh, item: ImportItem) -> tuple[np.ndarray, dict[str, Any]]:
    """``(4x4 file -> written transform, size record)`` of an item's loaded (untouched) mesh."""
    v = np.asarray(mesh.vertices, dtype=np.float64)[np.unique(mesh.faces)]
    up = orientation_matrix(item.up)
    if item.entry is not None:
        e = item.entry
        rot = e.model_rotation if e.model_rotation is not None else np.eye(3)
        rotated = v @ rot.T
        extent = np.ptp(rotated, axis=0)
        if not np.all(extent > 0):
            raise MeshError(f"{item.source}: {item.member}: flat model (extent {extent.tolist()}) cannot be "
                            "scaled to its catalogue size")
        # Sweet Home 3D model frame: x = width, y = height, z = depth (cm); written in metres
        stretch = np.diag(np.array([e.width, e.height, e.depth]) / extent)
        linear = 0.01 * up @ stretch @ rot
        size = {"width": e.width, "depth": e.depth, "height": e.height, "unit": "cm", "from": "catalogue"}
    else:
        linear = item.unit * up
        ext = np.ptp(v, axis=0)
        size = {"extent": [float(x) for x in ext], "unit": "file units", "metres_per_unit": item.unit,
                "from": "file"}
    moved = v @ linear.T
    lo, hi = moved.min(axis=0), moved.max(axis=0)
    t = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = linear, t
    return m, size


def _load(item: ImportItem, work: Path) -> tuple[trimesh.Trimesh, list[str]]:
    """The item's mesh as the file has it (axes and units untouched) and the warnings loading gave."""
    path = item.mesh_path
    if path is None:
        assert item.member is not None
        with zipfile.ZipFile(item.source) as zf:
            try:
                path = entry_model_files(zf, item.member, work / item.id, default_mtl=builtin_materials(zf))
            except EntryError as exc:
                raise EntryError(f"{item.source}: entry {item.entry.label if item.entry else item.id}: {exc}") from None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mesh = load_mesh(path, process=False)
    messages = [str(w.message).replace(str(work / item.id) + "/", "") for w in caught
                if issubclass(w.category, UserWarning)]
    return mesh, messages


def _import_one(item: ImportItem, out: Path, work: Path) -> dict[str, Any]:
    mesh, messages = _load(item, work)
    matrix, size = _transform(mesh, item)
    mesh.apply_transform(matrix)
    v = np.asarray(mesh.vertices)
    if not np.all(np.isfinite(v)):
        raise MeshError(f"{item.source}: {item.member or ''}: non-finite vertices after the transform")
    data = mesh.export(file_type="glb")
    atomic_write_bytes(out / f"{item.id}.glb", data)
    bounds = mesh.bounds
    e = item.entry
    record: dict[str, Any] = {
        "id": item.id, "file": f"{item.id}.glb", "name": item.name, "kind": item.kind,
        "source": str(item.source), "member": item.member,
        "catalogue": (item.catalogue.name if item.catalogue else None),
        "catalogue_id": (e.id if e else None), "entry": (e.index if e else None),
        "tags": (list(e.tags) if e else None), "category": (e.category if e else None),
        "creator": (e.creator if e else ""), "licence": (e.licence if e else ""),
        "original_size": size, "up": item.up,
        "model_rotation": (e.model_rotation.tolist() if e is not None and e.model_rotation is not None else None),
        "transform": matrix.tolist(),
        "size_m": [float(x) for x in bounds[1] - bounds[0]],
        "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
        "textured": mesh.visual.kind == "texture", "warnings": messages,
    }
    return record


# --------------------------------------------------------------------------- the import


def check_import_folder(out: Path) -> dict[str, Any] | None:
    """The earlier import's index when ``out`` holds one, ``None`` when ``out`` is absent or empty.

    Raises:
        ValueError: ``out`` is a file, or a non-empty folder that is not an import's output.
    """
    out = Path(out)
    if not out.exists():
        return None
    if not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    if not any(out.iterdir()):
        return None
    index = out / "index.json"
    try:
        old = json.loads(index.read_text())
    except (OSError, ValueError):
        old = None
    if not isinstance(old, dict) or old.get("kind") != IMPORT_KIND:
        raise ValueError(f"--out {out} is not empty and not an earlier import-meshes output (no {index} of "
                         f"kind {IMPORT_KIND!r}); use an empty or new folder")
    return old


def import_meshes(
    sources: list[Path],
    out: str | Path,
    settings: ImportSettings = ImportSettings(),
    log: Callable[[str], None] = print,
    progress: Callable[[Iterator], Iterator] | None = None,
) -> dict[str, Any]:
    """Import every selected object of ``sources`` into ``out``; returns (and writes) ``index.json``.

    ``out`` must be absent, empty or an earlier import (whose objects this import replaces).
    ``log`` gets one line per object taken, skipped or failed. Writes ``out/<id>.glb``,
    ``out/index.json`` and ``out/CREDITS.md``.
    """
    out = Path(out)
    settings.validate()
    old = check_import_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="anerf-import-") as tmp:
        scratch = Path(tmp)
        items, skipped, failed = find_import_items(list(sources), settings, scratch)
        for s in skipped:
            log(f"skip   {Path(s['source']).name}: {s['name']} (not selected)")
        for f in failed:
            log(f"FAILED {f['error']}")
        objects: list[dict[str, Any]] = []
        work = scratch / "models"
        iterator = progress(items) if progress is not None else items
        for item in iterator:
            try:
                record = _import_one(item, out, work)
            except (MeshError, EntryError, OSError, zipfile.BadZipFile) as exc:
                failed.append({"id": item.id, "source": str(item.source), "member": item.member,
                               "catalogue_id": item.entry.id if item.entry else None, "error": str(exc)})
                log(f"FAILED {item.id}: {exc}")
                continue
            objects.append(record)
            sx, sy, sz = record["size_m"]
            log(f"take   {item.id}: {item.name!r} {sx * 100:.1f} x {sy * 100:.1f} x {sz * 100:.1f} cm"
                + (f" by {record['creator']}" if record["creator"] else ""))
            for w in record["warnings"]:
                log(f"  warning: {item.id}: {w}")
    # objects of the earlier import that this one did not write again
    kept = {o["file"] for o in objects}
    for o in (old or {}).get("objects", []):
        stale = out / str(o.get("file", ""))
        if o.get("file") and o["file"] not in kept and stale.is_file() and stale.parent == out:
            stale.unlink()
    index = {
        "kind": IMPORT_KIND, "version": IMPORT_VERSION,
        "frame": "z up, metres, floor at z = 0, bounding box centred in x and y, front towards -y",
        "scale_rule": "metres: Sweet Home 3D entries at their catalogue width x depth x height (cm x 0.01); "
                      "other files: file units x metres_per_unit (--unit)",
        "settings": dataclasses.asdict(settings) | {"unit": str(settings.unit)},
        "sources": [str(s) for s in sources],
        "objects": objects, "skipped": skipped, "failed": failed,
        "counts": {"imported": len(objects), "skipped": len(skipped), "failed": len(failed)},
    }
    atomic_write_json(out / "index.json", index)
    atomic_write_bytes(out / "CREDITS.md", credits_markdown(objects).encode())
    return index


def credits_markdown(objects: list[dict[str, Any]]) -> str:
    """``CREDITS.md``: the attribution the CC-BY licences ask for, then every object's creator and licence."""
    lines = ["# Credits", "",
             "Meshes imported by `anerf import-meshes` (normalised: rotated, scaled and moved; see `index.json`).", ""]
    by = [o for o in objects if is_cc_by(o.get("licence") or "")]
    lines += ["## Creative Commons Attribution (CC-BY): attribution required", ""]
    if by:
        for o in by:
            lines.append(f"- \"{o['name']}\" by {o.get('creator') or 'unknown'}, from {o.get('catalogue') or o['source']}"
                         f" ({Path(o['source']).name}, {o.get('catalogue_id') or o['id']}); licence: {o['licence']}")
    else:
        lines.append("None of the objects.")
    lines += ["", "## Every object", "", "| object | name | creator | licence | source |", "|---|---|---|---|---|"]
    for o in objects:
        cells = [o["id"], o["name"], o.get("creator") or "unknown", o.get("licence") or "unknown (not in the source)",
                 f"{Path(o['source']).name}" + (f" {o['catalogue_id']}" if o.get("catalogue_id") else "")]
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def read_import_credits(meshes: str | Path) -> tuple[Path | None, dict[str, dict[str, Any]]]:
    """``(CREDITS.md or None, {object id: credit})`` of an import folder (or one mesh file in it).

    ``({}, None)`` when ``meshes`` is not an import's output. A credit holds the object's name,
    creator, licence, source and catalogue id; object ids are the GLB file stems, as ``prepare
    --meshes`` names them.
    """
    meshes = Path(meshes)
    folder = meshes if meshes.is_dir() else meshes.parent
    try:
        index = json.loads((folder / "index.json").read_text())
    except (OSError, ValueError):
        return None, {}
    if not isinstance(index, dict) or index.get("kind") != IMPORT_KIND:
        return None, {}
    credits = {}
    for o in index.get("objects", []):
        if meshes.is_file() and o.get("file") != meshes.name:
            continue
        credits[Path(o["file"]).stem] = {k: o.get(k) for k in ("name", "creator", "licence", "source", "catalogue",
                                                                "catalogue_id")}
    path = folder / "CREDITS.md"
    return (path if path.is_file() else None), credits


def copy_import_credits(meshes: str | Path, out: str | Path) -> dict[str, dict[str, Any]]:
    """Copy an import folder's ``CREDITS.md`` into a collection prepared from it; returns the credits."""
    credits_file, credits = read_import_credits(meshes)
    if credits_file is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(credits_file, Path(out) / "CREDITS.md")
    return credits
