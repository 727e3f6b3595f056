"""Sweet Home 3D furniture catalogues: ``.sh3f`` libraries and the application's default catalogue.

A ``.sh3f`` library is a zip archive with ``PluginFurnitureCatalog.properties`` at its root; the
application's jar holds its default catalogue at :data:`DEFAULT_CATALOGUE_MEMBER`. The catalogue is
a Java ``.properties`` file (:func:`parse_properties`): library keys (``id``, ``name``, ``license``,
...) and, per entry ``N``, keys ``KEY#N``: ``id``, ``name``, ``tags``, ``category``, ``model`` (an OBJ
path inside the archive, ``/`` = the archive root), ``width`` / ``depth`` / ``height`` (centimetres),
``creator``, optional ``modelRotation`` (9 numbers, a row-major 3x3 matrix) and ``license``.

Sweet Home 3D's model frame: y up, the front of the piece towards +z; the application rotates the
model by ``modelRotation`` (``p' = M p``), then scales its bounding box to exactly width (x) x height
(y) x depth (z). :func:`entry_model_files` extracts an entry's OBJ with the MTL and texture files it
names, so only that entry is read out of the archive. The application's own models name materials
(``usemtl amber``) without any ``mtllib``: they come from the material library built into its OBJ
loader, which :func:`builtin_materials` reads out of the jar the models come from.
"""

from __future__ import annotations

import posixpath
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "CATALOGUE_MEMBERS",
    "DEFAULT_CATALOGUE_MEMBER",
    "CatalogueEntry",
    "CatalogueError",
    "EntryError",
    "FurnitureCatalogue",
    "builtin_materials",
    "entry_model_files",
    "find_catalogue_member",
    "parse_properties",
    "read_catalogue",
]

PLUGIN_CATALOGUE_MEMBER = "PluginFurnitureCatalog.properties"
DEFAULT_CATALOGUE_MEMBER = "com/eteks/sweethome3d/io/DefaultFurnitureCatalog.properties"
#: where a catalogue sits in an archive, in the order they are looked for
CATALOGUE_MEMBERS = (PLUGIN_CATALOGUE_MEMBER, DEFAULT_CATALOGUE_MEMBER)


class CatalogueError(ValueError):
    """An archive has no readable furniture catalogue. The message names the file."""


class EntryError(ValueError):
    """One catalogue entry is unusable (a missing model, a bad size). The message names the entry and key."""


# --------------------------------------------------------------------------- .properties


_ESCAPES = {"t": "\t", "n": "\n", "r": "\r", "f": "\f"}


def _unescape(text: str) -> str:
    out, i = [], 0
    while i < len(text):
        c = text[i]
        if c != "\\" or i + 1 >= len(text):
            out.append(c)
            i += 1
            continue
        nxt = text[i + 1]
        if nxt == "u":
            digits = text[i + 2:i + 6]
            if len(digits) != 4 or not all(d in "0123456789abcdefABCDEF" for d in digits):
                raise ValueError(f"malformed \\uXXXX escape {text[i:i + 6]!r}")
            out.append(chr(int(digits, 16)))
            i += 6
        else:
            out.append(_ESCAPES.get(nxt, nxt))  # \: \= \# \\ and any other: the character itself
            i += 2
    return "".join(out)


def _ends_continued(line: str) -> bool:
    """An odd number of trailing backslashes continues the line (an even number are escapes)."""
    n = len(line) - len(line.rstrip("\\"))
    return n % 2 == 1


def _split_key(line: str) -> tuple[str, str]:
    """Key and raw value of a logical line: the key ends at the first unescaped ``=``, ``:`` or
    whitespace; whitespace, then one ``=`` / ``:``, then whitespace separate it from the value."""
    i = 0
    while i < len(line):
        c = line[i]
        if c == "\\":
            i += 2
            continue
        if c in "=: \t\f":
            break
        i += 1
    key, rest = line[:i], line[i:]
    rest = rest.lstrip(" \t\f")
    if rest[:1] in ("=", ":"):
        rest = rest[1:].lstrip(" \t\f")
    return key, rest


def parse_properties(text: str) -> dict[str, str]:
    """Parse Java ``.properties`` text (``java.util.Properties.load`` rules).

    Comment lines start with ``#`` or ``!``; a line ending in an odd number of backslashes continues
    on the next (whose leading whitespace is dropped); ``\\uXXXX``, ``\\t`` ``\\n`` ``\\r`` ``\\f`` and
    ``\\X`` (any other character: itself, e.g. ``\\:``) are unescaped in keys and values. A later
    key wins.

    Raises:
        ValueError: a malformed ``\\uXXXX`` escape (the message names the line number).
    """
    out: dict[str, str] = {}
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        start = i
        line = lines[i].lstrip(" \t\f")
        i += 1
        if not line or line[0] in "#!":
            continue
        while _ends_continued(line) and i < len(lines):
            line = line[:-1] + lines[i].lstrip(" \t\f")
            i += 1
        if _ends_continued(line):
            line = line[:-1]
        key, value = _split_key(line)
        try:
            out[_unescape(key)] = _unescape(value)
        except ValueError as exc:
            raise ValueError(f"line {start + 1}: {exc}") from None
    return out


def _decode(data: bytes) -> str:
    # as Java's PropertyResourceBundle: UTF-8, else ISO-8859-1 (the .properties default)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


# --------------------------------------------------------------------------- catalogue


@dataclass(frozen=True)
class CatalogueEntry:
    """One piece of furniture of a catalogue.

    Attributes:
        index: the ``N`` of its ``KEY#N`` keys.
        id: the catalogue id (``id#N``; ``#N`` when the catalogue has none).
        name, tags, category, creator, licence: as the catalogue says (licence: the entry's
            ``license#N``, else the library's ``license``).
        model: the OBJ's member path inside the archive (no leading ``/``); ``None`` if the key is missing.
        width, depth, height: size in centimetres (x, z, y of the model frame); ``None`` if missing.
        model_rotation: ``(3, 3)`` row-major matrix applied to the model first, or ``None``.
        keys: every ``KEY#N`` of the entry, unescaped.
    """

    index: int
    id: str
    name: str
    tags: tuple[str, ...]
    category: str
    creator: str
    licence: str
    model: str | None
    width: float | None
    depth: float | None
    height: float | None
    model_rotation: np.ndarray | None = field(default=None, compare=False)
    keys: dict[str, str] = field(default_factory=dict, compare=False)

    @property
    def search_text(self) -> str:
        """What ``--match`` sees: ``name | tags | category``."""
        return f"{self.name} | {', '.join(self.tags)} | {self.category}"

    @property
    def label(self) -> str:
        return f"#{self.index} {self.name!r} ({self.id})"

    def check(self) -> None:
        """Raise :class:`EntryError` naming the key when the entry cannot be imported."""
        if not self.model:
            raise EntryError(f"entry {self.label}: no model#{self.index}")
        for key in ("width", "depth", "height"):
            value = getattr(self, key)
            if value is None or not (np.isfinite(value) and value > 0):
                raise EntryError(f"entry {self.label}: {key}#{self.index}="
                                 f"{self.keys.get(key)!r} is not a positive size in cm")
        if self.model_rotation is not None:
            r = self.model_rotation
            if not np.all(np.isfinite(r)) or abs(abs(np.linalg.det(r)) - 1.0) > 1e-2:
                raise EntryError(f"entry {self.label}: modelRotation#{self.index} is not a rotation")


@dataclass(frozen=True)
class FurnitureCatalogue:
    """A parsed catalogue: the library's keys and its entries in index order."""

    path: Path
    member: str
    library: dict[str, str]
    entries: tuple[CatalogueEntry, ...]

    @property
    def name(self) -> str:
        return self.library.get("name") or self.path.stem

    @property
    def licence(self) -> str:
        return self.library.get("license", "")


def _float(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        return float(text.strip())
    except ValueError:
        return None


def _rotation(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        return np.full((3, 3), np.nan)
    if len(values) != 9:
        return np.full((3, 3), np.nan)
    return np.asarray(values, dtype=np.float64).reshape(3, 3)


def catalogue_from_properties(props: dict[str, str], path: Path, member: str) -> FurnitureCatalogue:
    """Build the catalogue of parsed ``.properties`` (library keys and ``KEY#N`` entries)."""
    library = {k: v for k, v in props.items() if "#" not in k}
    per_entry: dict[int, dict[str, str]] = {}
    for k, v in props.items():
        m = re.fullmatch(r"([A-Za-z]\w*)#(\d+)", k)
        if m:
            per_entry.setdefault(int(m[2]), {})[m[1]] = v
    entries = []
    for n in sorted(per_entry):
        e = per_entry[n]
        model = e.get("model")
        entries.append(CatalogueEntry(
            index=n, id=e.get("id", f"#{n}"), name=e.get("name", ""),
            tags=tuple(t.strip() for t in e.get("tags", "").split(",") if t.strip()),
            category=e.get("category", ""), creator=e.get("creator", ""),
            licence=e.get("license", library.get("license", "")),
            model=model.lstrip("/") if model else None,
            width=_float(e.get("width")), depth=_float(e.get("depth")), height=_float(e.get("height")),
            model_rotation=_rotation(e.get("modelRotation")), keys=e))
    return FurnitureCatalogue(path=path, member=member, library=library, entries=tuple(entries))


def find_catalogue_member(names: set[str] | list[str]) -> str | None:
    """The catalogue's member path among an archive's ``names``, or ``None``."""
    names = set(names)
    return next((m for m in CATALOGUE_MEMBERS if m in names), None)


def read_catalogue(path: str | Path) -> FurnitureCatalogue:
    """Read the furniture catalogue of a ``.sh3f`` library (or Sweet Home 3D's jar).

    Raises:
        CatalogueError: not a zip archive, no catalogue in it, or a malformed catalogue (named).
    """
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise CatalogueError(f"{path}: not a zip archive (a .sh3f library is one)")
    with zipfile.ZipFile(path) as zf:
        member = find_catalogue_member(zf.namelist())
        if member is None:
            raise CatalogueError(f"{path}: no furniture catalogue ({' or '.join(CATALOGUE_MEMBERS)}) in the archive")
        data = zf.read(member)
    try:
        props = parse_properties(_decode(data))
    except ValueError as exc:
        raise CatalogueError(f"{path}: {member}: {exc}") from None
    return catalogue_from_properties(props, path, member)


# --------------------------------------------------------------------------- model files


def _directive_files(text: str, keys: tuple[str, ...]) -> list[str]:
    out = []
    for line in text.splitlines():
        parts = line.strip().split(None, 1)
        if len(parts) == 2 and parts[0] in keys:
            value = parts[1].strip()
            # texture maps may carry options (-s 1 1 1 file); the file name is the tail
            out.append(value.split()[-1] if value.startswith("-") else value)
    return out


#: the class of Sweet Home 3D's OBJ loader inside its jar; its constant pool holds the built-in MTL text
OBJ_LOADER_CLASS = "com/eteks/sweethome3d/j3d/OBJLoader.class"


def builtin_materials(zf: zipfile.ZipFile) -> str | None:
    """The MTL text built into Sweet Home 3D's OBJ loader when ``zf`` is its jar, else ``None``.

    The text is one string constant of the class file: a ``CONSTANT_Utf8`` entry (tag 1, a 2-byte
    big-endian length, the bytes) that starts with ``newmtl``.
    """
    if OBJ_LOADER_CLASS not in zf.namelist():
        return None
    data = zf.read(OBJ_LOADER_CLASS)
    start = 0
    while (i := data.find(b"newmtl ", start)) >= 0:
        start = i + 1
        if i >= 3 and data[i - 3] == 1:
            n = int.from_bytes(data[i - 2:i], "big")
            return data[i:i + n].decode("utf-8", errors="replace")
    return None


_MTL_KEYS = ("map_Kd", "map_Ka", "map_d", "map_bump", "bump", "map_Ks")


def entry_model_files(zf: zipfile.ZipFile, model: str, dest: Path, default_mtl: str | None = None) -> Path:
    """Extract an entry's OBJ, the MTL files it names and their texture images into ``dest``.

    Files keep their paths relative to the OBJ's folder, so the OBJ's references resolve; a
    referenced file missing from the archive is left out (loading the mesh then warns). An OBJ
    naming no ``mtllib`` gets ``default_mtl`` (the application's built-in materials), when given.

    Raises:
        EntryError: the model is not in the archive.
    """
    names = set(zf.namelist())
    if model not in names:
        raise EntryError(f"model {model!r} is not in the archive")
    base = posixpath.dirname(model)
    dest = Path(dest)

    def extract(rel: str) -> bytes | None:
        member = posixpath.normpath(posixpath.join(base, rel.replace("\\", "/")))
        if member not in names or member.startswith("../"):
            return None
        data = zf.read(member)
        target = dest / posixpath.relpath(member, base or ".")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
        return data

    obj = extract(posixpath.basename(model))
    assert obj is not None
    obj_text = _decode(obj)
    if default_mtl is not None and not _directive_files(obj_text, ("mtllib",)):
        (dest / "sweethome3d_builtin.mtl").write_text(default_mtl)
        (dest / posixpath.basename(model)).write_text("mtllib sweethome3d_builtin.mtl\n" + obj_text)
    for lib in _directive_files(obj_text, ("mtllib",)):
        candidates = [lib, *lib.split()]  # a name with spaces, or several libraries
        for cand in candidates:
            mtl = extract(cand)
            if mtl is None:
                continue
            mtl_dir = posixpath.dirname(cand)
            for tex in _directive_files(_decode(mtl), _MTL_KEYS):
                extract(posixpath.join(mtl_dir, tex))
            if cand == lib:
                break
    return dest / posixpath.basename(model)
