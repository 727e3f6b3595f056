"""Export the surface of a run as a mesh (PLY / OBJ / GLB with vertex colours), or a point cloud.

Examples::

    anerf export-mesh runs/chair --out chair.ply                       # a fit in a box
    anerf export-mesh runs/chair --out chair.glb --resolution 512 --largest-component --faces 200000
    anerf export-mesh runs/fern --out fern.ply                         # NDC fit: a point cloud
    anerf export-mesh runs/chairs --out chairs.obj --seed 0 --identity 0 3   # generator identities

* ``anerf fit`` runs in a box: the density is sampled on a grid over the occupancy grid's occupied
  box (``--resolution`` cells on its longest side), the surface taken by marching cubes at the
  density where one step of the fit's renderer (its marching step) reaches opacity 0.5 (``--level`` overrides it), each vertex coloured
  by the field seen from outside along its normal. The fit works in the dataset's own world frame
  and units (the parsers change only the cameras' axes), so the mesh lies on the source scene.
* forward-facing (NDC / LLFF) runs have no closed surface: a coloured point cloud (PLY) from the
  rendered depth of the training views, in the units and axes of ``poses_bounds.npy`` (LLFF's
  rescale and recentring undone).
* ``anerf train`` runs: identities ``--identity K ...`` of the latent codes ``anerf sample --seed S``
  draws, one mesh each over the generator's object box, coloured by its appearance code.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from anerf.commands.arg_types import int_at_least, positive_float, positive_int

FORMATS = (".ply", ".obj", ".glb")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="run folder written by anerf fit or anerf train")
    parser.add_argument("--out", type=Path, required=True,
                        help="output file: .ply, .obj or .glb (several identities: FILE_idK.EXT each)")
    parser.add_argument("--resolution", type=int_at_least(8), default=256,
                        help="grid cells along the box's longest side (default 256)")
    parser.add_argument("--level", type=positive_float, default=None,
                        help="iso-density of the surface (default: ln 2 / the model's marching step: opacity 0.5 over one "
                             "step of its renderer)")
    parser.add_argument("--largest-component", action="store_true", help="keep only the largest connected piece")
    parser.add_argument("--faces", type=int_at_least(4), default=None,
                        help="decimate to at most this many faces (quadric decimation)")
    parser.add_argument("--checkpoint", choices=["latest", "best"], default=None,
                        help="which checkpoint of RUN/checkpoints (default: best for fits, latest for generators)")
    parser.add_argument("--seed", type=int, default=0, help="generators: seed of the latent codes (as anerf sample)")
    parser.add_argument("--identity", type=int_at_least(0), nargs="+", default=[0],
                        help="generators: which identities of that seed (default 0)")
    parser.add_argument("--raw", action="store_true", help="generators: the raw generator instead of its EMA")
    parser.add_argument("--points", type=positive_int, default=1_000_000,
                        help="NDC runs: at most this many points in the cloud")
    parser.add_argument("--device", default="cpu", help="torch device of the field queries (cpu, cuda)")


class ExportError(ValueError):
    """Bad input to the export: the message names the file and what is wrong."""


def _read_kind(run: Path) -> str:
    import json

    cfg = run / "config.json"
    if not cfg.is_file():
        raise ExportError(f"{run}: no config.json (not a run folder of anerf fit or anerf train)")
    try:
        meta = json.loads(cfg.read_text())
    except (OSError, ValueError) as exc:
        raise ExportError(f"{cfg}: not readable JSON ({exc})") from exc
    return "gan" if meta.get("kind") == "gan" else "fit"


def _output_paths(out: Path, identities: list[int]) -> list[Path]:
    if len(identities) == 1:
        return [out]
    return [out.with_name(f"{out.stem}_id{k}{out.suffix}") for k in identities]


#: world (z up) -> glTF's frame (y up, as the glTF spec has it): (x, y, z) -> (x, z, -y); Blender's and
#: three.js's glTF importers turn it back, so the mesh lands in the dataset's own axes
Z_UP_TO_GLTF = ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, -1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def _write_mesh(mesh, path: Path) -> None:
    """PLY / OBJ in world coordinates as they are; GLB turned into glTF's y-up frame (:data:`Z_UP_TO_GLTF`)."""
    import numpy as np

    from anerf.io import atomic_write_bytes

    if path.suffix == ".glb":
        mesh = mesh.copy()
        mesh.apply_transform(np.asarray(Z_UP_TO_GLTF))
    data = mesh.export(file_type=path.suffix[1:])
    atomic_write_bytes(path, data if isinstance(data, bytes) else data.encode())


def _mesh_summary(mesh, path: Path) -> dict:
    return {"out": str(path), "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
            "watertight": bool(mesh.is_watertight), "bounds": mesh.bounds.tolist()}


def _export_fit(args, summary: dict) -> None:
    from anerf.eval.field_surfaces import fit_surface_fields
    from anerf.eval.mesh_extraction import extract_mesh
    from anerf.train.fitted import load_fitted_run

    try:
        fitted = load_fitted_run(args.run, args.checkpoint or "best", max_test_views=1)
    except FileNotFoundError as exc:
        raise ExportError(str(exc)) from exc
    model = fitted.model.to(args.device)
    summary.update(kind="fit", checkpoint=str(fitted.checkpoint), step=fitted.step)
    if fitted.data.unbounded:
        _export_point_cloud(args, fitted, summary)
        return
    fields = fit_surface_fields(model, fitted.data.aabb)
    mesh = extract_mesh(fields.density, fields.box_min.numpy(), fields.box_max.numpy(), args.resolution,
                        level=fields.level if args.level is None else args.level, colour_fn=fields.colour,
                        largest_component=args.largest_component, face_budget=args.faces, device=args.device)
    _write_mesh(mesh, args.out)
    summary.update(box=[fields.box_min.tolist(), fields.box_max.tolist()],
                   level=fields.level if args.level is None else args.level, **_mesh_summary(mesh, args.out))


def _export_point_cloud(args, fitted, summary: dict) -> None:
    import numpy as np
    import torch
    import trimesh

    from anerf.data.parsers import parse_llff
    from anerf.geometry import RayBundle, ndc_rays, rays_from_cameras
    from anerf.progress import progress_bar

    if args.out.suffix != ".ply":
        raise ExportError(f"--out {args.out}: a forward-facing (NDC) run exports a point cloud, written as .ply only")
    data, model = fitted.data, fitted.model
    bg = fitted.background.for_evaluation().color
    points, colours = [], []
    bar = progress_bar(total=len(data.train), desc="point cloud", unit="view")
    with torch.no_grad():
        for k in range(len(data.train)):
            cams = data.train[k:k + 1]
            world = rays_from_cameras(cams).flatten()
            ndc = ndc_rays(RayBundle(world.origins, world.directions, world.z_scale), data.ndc_intrinsics, near=1.0)
            out = model.render(ndc.origins, ndc.directions, ndc.near, ndc.far, bg, training=False,
                               chunk=fitted.config.render_chunk)
            t, opacity = out["depth"].cpu().double(), out["opacity"].cpu()
            z_ndc = ndc.origins[:, 2].double() + t * ndc.directions[:, 2].double()
            # opaque pixels short of the NDC far plane (z' -> 1 is infinitely far)
            keep = (opacity > 0.5) & (z_ndc < 0.98)
            z = 2.0 / (1.0 - z_ndc[keep])
            o, d = world.origins[keep].double(), world.directions[keep].double()
            points.append(o + ((z - o[:, 2]) / d[:, 2])[:, None] * d)
            colours.append(out["rgb"].cpu()[keep].clamp(0, 1))
            bar.update(1)
    bar.close()
    pts = torch.cat(points).numpy()
    rgb = torch.cat(colours).numpy()
    if len(pts) == 0:
        raise ExportError(f"{args.run}: no training pixel is opaque in front of the far plane: the point cloud is empty")
    if len(pts) > args.points:
        pick = np.random.default_rng(0).permutation(len(pts))[:args.points]
        pts, rgb = pts[pick], rgb[pick]
    # back to the units and axes of poses_bounds.npy (LLFF's bd_factor rescale and recentring undone)
    world_from_original = parse_llff(data.source).metadata["world_from_original"].double().numpy()
    original = np.linalg.inv(world_from_original)
    pts = pts @ original[:3, :3].T + original[:3, 3]
    colours_u8 = np.concatenate([np.round(rgb * 255).astype(np.uint8), np.full((len(rgb), 1), 255, np.uint8)], 1)
    cloud = trimesh.PointCloud(pts, colors=colours_u8)
    _write_mesh(cloud, args.out)
    summary.update(out=str(args.out), points=int(len(pts)), bounds=cloud.bounds.tolist(),
                   note="forward-facing (NDC) run: no closed surface, wrote a coloured point cloud from the "
                        "rendered depth of the training views")
    print(f"note: {summary['note']}", file=sys.stderr)


def _export_generator(args, summary: dict) -> None:
    import torch

    from anerf.eval.field_surfaces import generator_surface_fields, has_density
    from anerf.eval.mesh_extraction import extract_mesh
    from anerf.train.gan_run import load_run

    try:
        r, meta = load_run(args.run, args.checkpoint or "latest")
    except FileNotFoundError as exc:
        raise ExportError(str(exc)) from exc
    G = (r.G if args.raw else r.G_ema).to(args.device).eval()
    ok, why = has_density(G)
    if not ok:
        raise ExportError(f"{args.run}: model {r.config.model!r} cannot be exported as a mesh: {why}")
    n = max(args.identity) + 1
    zs, za = G.sample_latents(n, torch.Generator().manual_seed(args.seed))
    meshes = []
    for k, path in zip(args.identity, _output_paths(args.out, args.identity)):
        fields = generator_surface_fields(G, zs[k:k + 1], za[k:k + 1])
        mesh = extract_mesh(fields.density, fields.box_min.numpy(), fields.box_max.numpy(), args.resolution,
                            level=fields.level if args.level is None else args.level, colour_fn=fields.colour,
                            largest_component=args.largest_component, face_budget=args.faces, device=args.device)
        _write_mesh(mesh, path)
        meshes.append({"identity": k, **_mesh_summary(mesh, path)})
    summary.update(kind="gan", model=r.config.model, step=meta["step"], seed=args.seed, meshes=meshes,
                   box=[G.aabb[0].tolist(), G.aabb[1].tolist()])


def run(args: argparse.Namespace) -> int:
    from anerf.data.parsers import DatasetError
    from anerf.eval.field_surfaces import NoDensityError
    from anerf.eval.mesh_extraction import EmptyFieldError
    from anerf.io import UnwritableOutput, check_writable_file, dumps_strict

    summary: dict = {"run": str(args.run)}
    try:
        if args.out.suffix.lower() not in FORMATS:
            raise ExportError(f"--out {args.out}: the file name must end in one of {', '.join(FORMATS)}")
        args.out = args.out.with_suffix(args.out.suffix.lower())
        check_writable_file(args.out)
        if not args.run.is_dir():
            raise ExportError(f"{args.run}: no such run folder")
        if _read_kind(args.run) == "gan":
            _export_generator(args, summary)
        else:
            _export_fit(args, summary)
    except (EmptyFieldError, NoDensityError) as exc:
        print(f"error: {args.run}: {exc}", file=sys.stderr)
        return 2
    except (ExportError, UnwritableOutput, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(dumps_strict(summary))
    return 0
