"""The meshes of a prepared collection's objects, rebuilt from what each ``manifest.json`` records.

``anerf prepare`` records, per object: the source (``{"kind": "procedural_chair", "seed"}`` or
``{"kind": "file", "path"}``, the path absolute), the chair's parameters (``generator.params``), the
mesh file's sha256 and face count (``mesh``), the up axis it was read with (``options.up_axis``) and
the similarity that put it into the dataset's world frame (``normalisation``). That world frame is
the generator's object frame too: a GAN trained on the collection renders in the collection's box
(``[-1, 1]^3``) with the collection's poses.

A mesh that cannot be rebuilt -- a collection prepared before one of these was recorded, a mesh file
moved or changed since -- is left out with the reason (:class:`CollectionMeshes`'s ``skipped``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

__all__ = ["CollectionMeshes", "rebuild_object_mesh", "object_folders", "collection_meshes"]


@dataclass
class CollectionMeshes:
    """Rebuilt meshes of a prepared collection.

    Attributes:
        meshes: ``trimesh.Trimesh`` per object, in the dataset's world (= the generator's object) frame.
        ids: the objects' ids, in the order of ``meshes``.
        skipped: ``{object id: reason}`` of the objects left out.
        source: the collection's folder.
    """

    meshes: list
    ids: list[str]
    skipped: dict[str, str] = field(default_factory=dict)
    source: Path | None = None

    def __len__(self) -> int:
        return len(self.meshes)


def object_folders(root: Path) -> list[Path]:
    """The object folders of a prepared dataset: those ``index.json`` lists, or ``root`` itself (one object)."""
    root = Path(root)
    if (root / "index.json").is_file():
        return [root / o["path"] for o in json.loads((root / "index.json").read_text()).get("objects", [])]
    return [root]


def rebuild_object_mesh(manifest: dict[str, Any], root: Path):
    """A prepared object's mesh (from its ``manifest.json``) in the dataset's world frame, or a string saying
    why it cannot be rebuilt (unknown source, missing or changed mesh file, no recorded normalisation or
    chair parameters). A relative file path is tried as given and against ``root``."""
    from anerf.data.meshes import ChairParams, MeshNormalisation, build_chair_mesh, load_mesh

    source = manifest.get("source") or {}
    if "normalisation" not in manifest:
        return "manifest records no mesh normalisation"
    norm = MeshNormalisation.from_dict(manifest["normalisation"])
    if source.get("kind") == "procedural_chair":
        gen = manifest.get("generator") or {}
        if "params" not in gen:
            return "manifest records no procedural chair parameters"
        mesh = build_chair_mesh(ChairParams.from_dict(gen["params"]), normalise=False)  # chair frame
    elif source.get("kind") == "file":
        path = Path(source.get("path", ""))
        found = next((p for p in (path, Path(root) / path) if p.is_file()), None)
        if found is None:
            return f"mesh file {path} not found"
        sha = (manifest.get("mesh") or {}).get("sha256")
        if sha is not None and hashlib.sha256(found.read_bytes()).hexdigest() != sha:
            return f"mesh file {found} changed since the dataset was prepared (sha256 differs)"
        mesh = load_mesh(found, up_axis=(manifest.get("options") or {}).get("up_axis", "z"))
    else:
        return f"unknown mesh source {source!r}"
    mesh.apply_transform(norm.matrix())
    expected = (manifest.get("mesh") or {}).get("faces")
    if expected is not None and len(mesh.faces) != int(expected):
        return f"rebuilt mesh has {len(mesh.faces)} faces, the manifest records {expected}"
    return mesh


def collection_meshes(root: str | Path, max_objects: int | None = None, seed: int = 0) -> CollectionMeshes:
    """The meshes of a prepared collection's objects (module docstring), each rebuilt from its manifest.

    Args:
        root: a prepared dataset (``index.json`` + object folders, or one object's folder).
        max_objects: at most this many objects, a random subset chosen by ``seed`` (in listing order).
        seed: the subset's seed.

    Raises:
        ValueError: ``root`` is not a prepared dataset.
    """
    root = Path(root)
    if not ((root / "index.json").is_file() or (root / "manifest.json").is_file()):
        raise ValueError(f"{root}: not a prepared dataset (no index.json or manifest.json)")
    folders = object_folders(root)
    if max_objects is not None and len(folders) > max_objects:
        keep = torch.randperm(len(folders), generator=torch.Generator().manual_seed(seed))[:max_objects]
        folders = [folders[i] for i in keep.sort().values.tolist()]
    out = CollectionMeshes([], [], {}, root)
    for folder in folders:
        oid = folder.name if folder != root else root.name
        manifest_path = folder / "manifest.json"
        if not manifest_path.is_file():
            out.skipped[oid] = "no manifest.json"
            continue
        manifest = json.loads(manifest_path.read_text())
        oid = manifest.get("object_id", oid)
        try:
            mesh = rebuild_object_mesh(manifest, root)
        except Exception as exc:  # noqa: BLE001 - one unreadable mesh leaves only that object out
            mesh = f"{type(exc).__name__}: {exc}"
        if isinstance(mesh, str):
            out.skipped[oid] = mesh
            continue
        out.meshes.append(mesh)
        out.ids.append(oid)
    return out
