"""Importing real mesh libraries (anerf.data.meshes.sweethome3d, .importing; anerf import-meshes)."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from anerf.cli import main
from anerf.data.meshes import load_mesh
from anerf.data.meshes.importing import ImportSettings, import_meshes, read_import_credits, select_entries
from anerf.data.meshes.sweethome3d import catalogue_from_properties, parse_properties, read_catalogue

# the seats of BlendSwap-CC-0.sh3f (catalogue ids after '#'), read off its catalogue by hand: every
# entry named or tagged chair / armchair / stool / seat, less its two corner sofas (tagged "Seat")
BLENDSWAP_SEATS = {
    "armchair", "oakChair", "plasticChair", "relaxChair", "silla2", "stool", "deckChair", "sillaBlanca",
    "armchair2", "chair", "modernArmchair", "antiqueChair", "chairWithCushion", "chair2", "foldingChair",
    "osakaChair", "winchesterArmchair", "designChair", "stool2", "thonet",
}


@pytest.fixture(scope="module")
def blendswap(shared_data: Path) -> Path:
    path = shared_data / "meshes" / "sweethome3d" / "BlendSwap-CC-0.sh3f"
    if not path.is_file():
        pytest.skip(f"shared Sweet Home 3D library not found at {path}")
    return path


def _quiet(_line: str) -> None:
    pass


# --------------------------------------------------------------------------- .properties and catalogues


def test_properties_escapes_continuations_and_separators():
    text = "\n".join([
        "# a comment",
        "   ! another comment \\",
        "plain=value",
        "colon:value two",
        "space value three",
        "  spaced   =   padded  ",
        "euro=10\\u20ac",
        "escaped\\:key\\ name=a\\:b\\=c\\#d",
        "tabs=a\\tb\\nc",
        "long=first, \\",
        "     second, \\",
        "\tthird",
        "backslash=ends\\\\",
        "next=not continued",
        "empty=",
        "plain=later wins",
        "dangling=x\\",
    ])
    assert parse_properties(text) == {
        "plain": "later wins", "colon": "value two", "space": "value three", "spaced": "padded  ",
        "euro": "10\u20ac", "escaped:key name": "a:b=c#d", "tabs": "a\tb\nc", "long": "first, second, third",
        "backslash": "ends\\", "next": "not continued", "empty": "", "dangling": "x",
    }
    with pytest.raises(ValueError, match="line 2"):
        parse_properties("ok=1\nbad=\\u12x4")


def _catalogue_text(entries: list[dict[str, str]], library: dict[str, str] | None = None) -> str:
    lines = [f"{k}={v}" for k, v in (library or {"id": "test", "name": "Test library", "license": "Public domain"}).items()]
    for n, e in enumerate(entries, start=1):
        lines += [f"{k}#{n}={v}" for k, v in e.items()]
    return "\n".join(lines) + "\n"


def test_catalogue_entries_and_default_seat_selection():
    entries = [
        {"id": "t#chair", "name": "Chair", "tags": "Test, Seat", "category": "Living room"},
        {"id": "t#sofa", "name": "Corner sofa", "tags": "Test, Couch, Seat", "category": "Living room"},
        {"id": "t#stool", "name": "Stool", "tags": "Test", "category": "Kitchen"},
        {"id": "t#car", "name": "Seat Leon", "tags": "Car", "category": "Vehicles"},
        {"id": "t#table", "name": "Table", "tags": "Test", "category": "Kitchen"},
        {"id": "t#arm", "name": "Rattan armchair", "tags": "Outdoor", "category": "Exterior",
         "license": "CC-BY 3.0", "modelRotation": "1 0 0 0 0 1 0 -1 0"},
        {"id": "t#armless", "name": "Chairside table", "tags": "Test", "category": "Living room"},
    ]
    cat = catalogue_from_properties(parse_properties(_catalogue_text(entries)), Path("t.sh3f"), "x")
    assert [e.id for e in cat.entries] == [e["id"] for e in entries]
    assert cat.licence == "Public domain" and cat.entries[0].licence == "Public domain"
    assert cat.entries[5].licence == "CC-BY 3.0"
    np.testing.assert_array_equal(cat.entries[5].model_rotation, [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    taken, skipped = select_entries(cat.entries, ImportSettings())
    assert [e.id for e in taken] == ["t#chair", "t#stool", "t#arm"]  # "Chairside" is no word match
    assert len(taken) + len(skipped) == len(entries)
    # a given --match has no default exclusion; --exclude "" lifts the default one
    assert [e.id for e in select_entries(cat.entries, ImportSettings(match="sofa"))[0]] == ["t#sofa"]
    assert [e.id for e in select_entries(cat.entries, ImportSettings(exclude=""))[0]] == \
        ["t#chair", "t#sofa", "t#stool", "t#car", "t#arm"]
    with pytest.raises(ValueError, match="--match"):
        ImportSettings(match="(").validate()


def test_default_selection_takes_the_blendswap_seats(blendswap):
    cat = read_catalogue(blendswap)
    assert cat.licence == "Public domain" and len(cat.entries) == 175
    taken, _ = select_entries(cat.entries, ImportSettings())
    assert {e.id.rpartition("#")[2] for e in taken} == BLENDSWAP_SEATS


# --------------------------------------------------------------------------- orientation and size


def test_blendswap_chairs_match_their_catalogue_size_and_face_minus_y(blendswap, tmp_path):
    # six entries: three armchairs, the oak and Osaka chairs, the deck chair (it has a modelRotation)
    settings = ImportSettings(match=r"^(Deck chair|Osaka chair|Oak chair|Armchair) \|")
    index = import_meshes([blendswap], tmp_path / "out", settings, log=_quiet)
    cat = {e.id: e for e in read_catalogue(blendswap).entries}
    assert index["counts"]["imported"] == 6 and not index["failed"]
    assert any(o["model_rotation"] is not None for o in index["objects"])
    for o in index["objects"]:
        e = cat[o["catalogue_id"]]
        mesh = load_mesh(tmp_path / "out" / o["file"])  # as prepare --meshes reads it (z up kept)
        lo, hi = mesh.bounds
        want = np.array([e.width, e.depth, e.height]) / 100.0  # the common scale: cm -> m
        np.testing.assert_allclose(hi - lo, want, rtol=0.01, err_msg=o["id"])
        assert abs(lo[2]) < 1e-6 * e.height  # on the floor
        np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-6)  # centred in x and y
        # the catalogue's proportions are the model's: the per-axis stretch is nearly uniform
        # (a wrong axis order would stretch some axis by tens of percent)
        s = np.linalg.svd(np.asarray(o["transform"])[:3, :3], compute_uv=False)
        assert s.max() / s.min() < 1.01, o["id"]
        # the back rest is behind the seat: the top quarter of the chair lies at +y (front -y)
        v = np.asarray(mesh.vertices)
        top = v[v[:, 2] > 0.75 * hi[2]]
        assert top[:, 1].mean() > 0.1 * (hi[1] - lo[1]), o["id"]


# --------------------------------------------------------------------------- materials


def _quad_obj(folder: Path, name: str, mtl_lines: list[str]) -> Path:
    """A unit square in the z = 0 plane with UVs, and its MTL."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.mtl").write_text("\n".join(["newmtl m", *mtl_lines]) + "\n")
    (folder / f"{name}.obj").write_text("\n".join([
        f"mtllib {name}.mtl", "v 0 0 0", "v 1 0 0", "v 1 1 0", "v 0 1 0",
        "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "usemtl m", "f 1/1 2/2 3/3", "f 1/1 3/3 4/4"]) + "\n")
    return folder / f"{name}.obj"


# quadrant colours of the test texture (image rows run top = v 1 down to v 0)
_QUADRANTS = {"top_left": (220, 30, 40), "top_right": (30, 200, 60), "bottom_left": (40, 60, 210),
              "bottom_right": (230, 210, 50)}


def _texture(path: Path) -> None:
    img = np.zeros((16, 16, 3), np.uint8)
    img[:8, :8], img[:8, 8:] = _QUADRANTS["top_left"], _QUADRANTS["top_right"]
    img[8:, :8], img[8:, 8:] = _QUADRANTS["bottom_left"], _QUADRANTS["bottom_right"]
    Image.fromarray(img).save(path)


def _render_from_above(glb: Path, res: int = 48) -> np.ndarray:
    """``(res, res, 4)`` uint8 unlit render of an imported mesh, the camera over it looking down -z,
    image right = +x and image up = +y."""
    from anerf.data.render import MeshRenderer
    from anerf.geometry.cameras import Cameras, Intrinsics

    mesh = load_mesh(glb)
    c = mesh.bounds.mean(axis=0)
    c2w = torch.eye(4, dtype=torch.float64)
    c2w[:3, :3] = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]], dtype=torch.float64)  # OpenCV: y down
    c2w[:3, 3] = torch.tensor([c[0], c[1], 3.0], dtype=torch.float64)
    intr = Intrinsics.from_fov(math.radians(20.0), res, res, dtype=torch.float64)
    with MeshRenderer(res, res, lighting="flat", background="black", uint8=True) as r:
        r.set_mesh(mesh)
        return r.render(Cameras(intr, c2w[None])).rgba[0].numpy()


def test_texture_and_material_colour_reach_the_render(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    _texture(src / "tex.png")
    _quad_obj(src, "textured", ["Kd 1 1 1", "map_Kd tex.png"])
    _quad_obj(src, "plain", ["Kd 0.2 0.6 0.4"])
    index = import_meshes([src], tmp_path / "out", ImportSettings(up="z"), log=_quiet)
    by_name = {o["name"]: o for o in index["objects"]}
    assert by_name["textured"]["textured"] and not by_name["plain"]["textured"]
    img = _render_from_above(tmp_path / "out" / by_name["textured"]["file"])
    n = img.shape[0]
    q = n // 8  # sample well inside each quadrant (the quad spans about 0.7 of the image)
    h = n // 2
    samples = {"top_left": img[h - 2 * q, h - 2 * q], "top_right": img[h - 2 * q, h + 2 * q],
               "bottom_left": img[h + 2 * q, h - 2 * q], "bottom_right": img[h + 2 * q, h + 2 * q]}
    for where, rgb in _QUADRANTS.items():
        np.testing.assert_allclose(samples[where][:3], rgb, atol=3, err_msg=where)
    plain = _render_from_above(tmp_path / "out" / by_name["plain"]["file"])
    np.testing.assert_allclose(plain[h, h, :3], np.round(np.array([0.2, 0.6, 0.4]) * 255), atol=3)


def test_missing_texture_warns_with_its_name_and_keeps_the_material_colour(tmp_path):
    _quad_obj(tmp_path / "src", "lost", ["Kd 0.8 0.3 0.1", "map_Kd gone_away.png"])
    lines: list[str] = []
    index = import_meshes([tmp_path / "src"], tmp_path / "out", ImportSettings(up="z"), log=lines.append)
    (o,) = index["objects"]
    assert any("gone_away.png" in w for w in o["warnings"])
    assert any("warning" in line and "gone_away.png" in line for line in lines)
    img = _render_from_above(tmp_path / "out" / o["file"])
    h = img.shape[0] // 2
    np.testing.assert_allclose(img[h, h, :3], np.round(np.array([0.8, 0.3, 0.1]) * 255), atol=3)


# --------------------------------------------------------------------------- bad input and the command


_BOX_OBJ = "\n".join(["v 0 0 0", "v 40 0 0", "v 40 90 0", "v 0 90 0", "v 0 0 50", "v 40 0 50", "v 40 90 50",
                      "v 0 90 50", "f 1 2 3", "f 1 3 4", "f 5 6 7", "f 5 7 8", "f 1 2 6", "f 1 6 5"]) + "\n"


def _library(path: Path, entries: list[tuple[dict[str, str], str | None]], catalogue: bool = True) -> Path:
    """A tiny .sh3f: ``(catalogue keys, OBJ text or None = not in the archive)`` per entry."""
    with zipfile.ZipFile(path, "w") as zf:
        if catalogue:
            zf.writestr("PluginFurnitureCatalog.properties", _catalogue_text([e for e, _ in entries]))
        for e, obj in entries:
            if obj is not None:
                zf.writestr(e["model"].lstrip("/"), obj)
    return path


def _entry(key: str, name: str = "Chair", size: tuple[float, float, float] = (40, 50, 90)) -> dict[str, str]:
    return {"id": f"t#{key}", "name": name, "tags": "Seat", "category": "Test", "model": f"/t/{key}/{key}.obj",
            "width": str(size[0]), "depth": str(size[1]), "height": str(size[2]), "creator": f"maker of {key}"}


def test_bad_entries_are_named_skipped_and_counted(tmp_path, capsys):
    lib = _library(tmp_path / "tiny.sh3f", [
        (_entry("good", size=(80, 100, 180)), _BOX_OBJ),
        (_entry("nomodel"), None),
        (_entry("nofaces"), "v 0 0 0\nv 1 0 0\nv 0 1 0\n"),
        (_entry("nan"), "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"),
        (_entry("sofa", name="Sofa"), _BOX_OBJ),
    ])
    empty = _library(tmp_path / "nocat.sh3f", [(_entry("x"), _BOX_OBJ)], catalogue=False)
    out = tmp_path / "out"
    assert main(["import-meshes", str(lib), str(empty), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "imported 1 object(s)" in captured.out and "skipped 1 not selected, 4 failed" in captured.out
    for name in ("nomodel", "nofaces", "nan", "nocat.sh3f"):
        assert name in captured.err, name
    assert "no triangle faces" in captured.err and "non-finite" in captured.err
    assert "no furniture catalogue" in captured.err
    index = json.loads((out / "index.json").read_text())
    (good,) = index["objects"]
    assert good["creator"] == "maker of good" and good["licence"] == "Public domain"
    np.testing.assert_allclose(good["size_m"], [0.8, 1.0, 1.8])  # width, depth, height in metres
    assert good["original_size"] == {"width": 80.0, "depth": 100.0, "height": 180.0, "unit": "cm",
                                     "from": "catalogue"}
    # the recorded transform maps the file's vertices onto the written ones
    v = np.array([[float(x) for x in line.split()[1:]] for line in _BOX_OBJ.splitlines() if line.startswith("v ")])
    m = np.asarray(good["transform"])
    written = load_mesh(out / good["file"]).vertices
    np.testing.assert_allclose(np.sort(v @ m[:3, :3].T + m[:3, 3], axis=0), np.sort(written, axis=0), atol=1e-9)
    assert "maker of good" in (out / "CREDITS.md").read_text()
    # a rerun replaces the earlier import; --allow-failures exits 0
    assert main(["import-meshes", str(lib), "--out", str(out), "--allow-failures", "--quiet"]) == 0
    # a foreign non-empty folder is refused, untouched
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["import-meshes", str(lib), "--out", str(foreign)]) == 2
    assert "not an earlier import" in capsys.readouterr().err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]


def test_shapenet_tree_and_y_up_glb_and_zip(tmp_path):
    # a box 0.4 wide, 1.0 tall (y) and 0.6 deep, with a marker vertex at +z (the front of a ShapeNet model)
    box = trimesh.creation.box(extents=(0.4, 1.0, 0.6))
    front = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    front.apply_translation((0.0, 0.0, 0.35))
    model = trimesh.util.concatenate([box, front])
    obj_dir = tmp_path / "shapenet" / "03001627" / "abc123" / "models"
    obj_dir.mkdir(parents=True)
    (obj_dir / "model_normalized.obj").write_text(trimesh.exchange.obj.export_obj(model, include_texture=False))
    (obj_dir / "model_normalized.json").write_text("{}")  # ShapeNet's side files are not meshes
    glb_dir = tmp_path / "glbs"
    glb_dir.mkdir()
    (glb_dir / "thing.glb").write_bytes(model.export(file_type="glb"))
    with zipfile.ZipFile(tmp_path / "pack.zip", "w") as zf:
        zf.writestr("inner/thing.off", trimesh.exchange.off.export_off(model))
    index = import_meshes([tmp_path / "shapenet", glb_dir, tmp_path / "pack.zip"], tmp_path / "out",
                          ImportSettings(), log=_quiet)
    assert index["counts"] == {"imported": 3, "skipped": 0, "failed": 0}
    shapenet = next(o for o in index["objects"] if o["kind"] == "shapenet")
    assert shapenet["name"] == "abc123" and shapenet["up"] == "y"
    glb = next(o for o in index["objects"] if o["file"].startswith("thing"))
    off = next(o for o in index["objects"] if o["file"].startswith("pack"))
    assert glb["up"] == "y" and off["up"] == "z"
    for o in (shapenet, glb):  # y up: 1.0 tall, the marker at -y (the chair front)
        mesh = load_mesh(tmp_path / "out" / o["file"])
        np.testing.assert_allclose(mesh.bounds[1] - mesh.bounds[0], [0.4, 0.7, 1.0], atol=1e-9)
        assert mesh.bounds[0, 1] == pytest.approx(-0.35) and mesh.bounds[0, 2] == pytest.approx(0.0)
        marker = mesh.vertices[np.abs(mesh.vertices[:, 0]) < 0.051]
        assert marker[:, 1].min() == pytest.approx(-0.35)
    mesh = load_mesh(tmp_path / "out" / off["file"])  # OFF is z up: axes kept
    np.testing.assert_allclose(mesh.bounds[1] - mesh.bounds[0], [0.4, 1.0, 0.7], atol=1e-9)
    # --up and --unit override the formats' conventions
    index = import_meshes([glb_dir], tmp_path / "out2", ImportSettings(up="z", unit="cm"), log=_quiet)
    mesh = load_mesh(tmp_path / "out2" / index["objects"][0]["file"])
    np.testing.assert_allclose(mesh.bounds[1] - mesh.bounds[0], [0.004, 0.01, 0.007], atol=1e-12)


def test_prepare_copies_the_credits_into_the_collection(tmp_path):
    text = _catalogue_text([_entry("a"), _entry("b")], {"id": "cc", "name": "CC lib",
                                                         "license": "Creative Commons Attribution 3.0"})
    lib2 = tmp_path / "by.sh3f"
    with zipfile.ZipFile(lib2, "w") as zf:
        zf.writestr("PluginFurnitureCatalog.properties", text)
        for key in ("a", "b"):
            zf.writestr(f"t/{key}/{key}.obj", _BOX_OBJ)
    imported = tmp_path / "imported"
    assert main(["import-meshes", str(lib2), "--out", str(imported), "--quiet"]) == 0
    credits_md = (imported / "CREDITS.md").read_text()
    assert "attribution required" in credits_md and "\"Chair\" by maker of a" in credits_md
    _, credits = read_import_credits(imported)
    assert set(credits) == {"by__a", "by__b"}
    col = tmp_path / "col"
    assert main(["prepare", "--meshes", str(imported), "--out", str(col), "--views", "2", "--res", "16",
                 "--quiet"]) == 0
    assert (col / "CREDITS.md").read_text() == credits_md
    index = json.loads((col / "index.json").read_text())
    assert {o["id"] for o in index["objects"]} == set(index["credits"]) == {"by__a", "by__b"}
    assert index["credits"]["by__a"]["creator"] == "maker of a"


def test_builtin_materials_of_the_application_jar_colour_its_models(tmp_path):
    from anerf.data.meshes.sweethome3d import DEFAULT_CATALOGUE_MEMBER, OBJ_LOADER_CLASS

    mtl = b"newmtl brick\nKd 0.7 0.2 0.1\nillum 1\n"
    # a class file's CONSTANT_Utf8: tag 1, big-endian length, the bytes
    loader_class = b"\xca\xfe\xba\xbe" + b"\x00" * 8 + b"\x01" + len(mtl).to_bytes(2, "big") + mtl + b"\x07\x00\x02"
    entry = _entry("plain") | {"model": "/com/eteks/res/plain.obj"}
    jar = tmp_path / "app.jar"
    with zipfile.ZipFile(jar, "w") as zf:
        zf.writestr(DEFAULT_CATALOGUE_MEMBER, _catalogue_text([entry]))
        zf.writestr(OBJ_LOADER_CLASS, loader_class)
        zf.writestr("com/eteks/res/plain.obj", "usemtl brick\n" + _BOX_OBJ)
    index = import_meshes([jar], tmp_path / "out", ImportSettings(), log=_quiet)
    (o,) = index["objects"]
    mesh = load_mesh(tmp_path / "out" / o["file"])
    np.testing.assert_allclose(mesh.visual.vertex_colors[:, :3].mean(axis=0), [178.5, 51, 25.5], atol=1)


def test_imported_blendswap_seats_prepare_into_a_multiview_consistent_collection(blendswap, tmp_path):
    from anerf.eval.dataset_check import check_dataset

    imported = tmp_path / "imported"
    import_meshes([blendswap], imported, ImportSettings(match=r"^(Armchair|Deck chair|Chair with cushion) \|"),
                  log=_quiet)
    col = tmp_path / "col"
    assert main(["prepare", "--meshes", str(imported), "--out", str(col), "--views", "8", "--res", "32",
                 "--sampler", "chairs3d", "--quiet"]) == 0
    index = json.loads((col / "index.json").read_text())
    assert len(index["objects"]) == 5 and not index["failed"] and set(index["credits"]) == \
        {o["id"] for o in index["objects"]}
    report = check_dataset(col)  # the command's 20 pairs per object
    assert report["passed"] and report["objects"] == 5, {k: report[k] for k in ("failed_objects", "per_object")}
    assert not report["untestable_objects"]
