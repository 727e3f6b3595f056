"""Pictures of a trained generator (``anerf sample RUN``).

* ``identities.png``: ``n`` identities (latent codes) from one canonical view (median azimuth /
  elevation / radius of the pose prior);
* ``depth.png``: their expected z-depth (near dark, far light; background white);
* ``orbit_XX.gif`` per identity and ``orbits.gif`` (all identities tiled): a full turn at the
  prior's median elevation -- the test of 3D consistency a 2D GAN cannot pass;
* ``swap.png``: rows share the shape code ``z_shape``, columns share the appearance code
  ``z_app`` (the paper's Figure 5);
* ``meshes.png`` (generators with a density): each identity's surface extracted by marching cubes
  (:mod:`anerf.eval.mesh_extraction`, a 64-cell grid over the object box), shaded, from two views;
* ``real_poses.png`` (prepared datasets): real views next to samples rendered at those poses;
* ``summary.json``: what was written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from anerf.io import atomic_save_image, atomic_write_json

__all__ = ["render_batch", "write_samples"]


def _to_uint8(x: np.ndarray) -> np.ndarray:
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


def render_batch(G, zs, za, c2w, chunk: int) -> dict[str, torch.Tensor]:
    """Render codes ``zs, za`` at poses ``c2w (B, 4, 4)`` in batches of 16 without gradients:
    ``rgb (B, H, W, 3)`` in ``[0, 1]`` and ``depth (B, H, W)`` where the pixel is more than half
    opaque (0 elsewhere; ``None`` for generators without depth)."""
    out = []
    with torch.no_grad():
        for k in range(0, c2w.shape[0], 16):
            out.append(G.render(zs[k:k + 16], za[k:k + 16], c2w[k:k + 16], None, training=False, chunk=chunk))
    rgb = torch.cat([o["rgb"] for o in out]).clamp(0, 1).permute(0, 2, 3, 1)
    depth = None
    if out[0]["depth"] is not None:
        # the renderer's depth is already normalised by opacity (composite's "depth"); keep it where
        # the pixel is mostly opaque (faint fog elsewhere would otherwise paint the whole background)
        d = torch.cat([o["depth"] for o in out])
        a = torch.cat([o["opacity"] for o in out])
        depth = torch.where(a > 0.5, d, torch.zeros_like(d))
    return {"rgb": rgb, "depth": depth}


def write_samples(G, out: str | Path, *, n: int = 16, seed: int = 0, orbit: bool = True, frames: int = 36,
                  chunk: int = 16384, collection=None, gif_scale: int = 2,
                  mesh_resolution: int = 64) -> dict[str, Any]:
    """Write the pictures listed in the module docstring for generator ``G`` (usually the EMA one).

    Args:
        G: a :class:`~anerf.models.gan.generator.RadianceGenerator` (or the 2D baseline: no depth, no orbit).
        out: output folder.
        n: identities.
        seed: seed of the latent codes.
        orbit: write orbit GIFs.
        frames: frames per orbit.
        collection: the training :class:`~anerf.data.collections.ImageCollection` (real-pose renders).
        gif_scale: nearest-neighbour upscaling of GIF frames (small images are hard to see).
        mesh_resolution: grid cells per side of the meshes in ``meshes.png`` (0: no meshes).
    """
    import imageio.v3 as iio

    from anerf.geometry import canonical_view, look_at, orbit_poses
    from anerf.viz.image_grid import depth_to_gray, image_grid

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    G.eval()
    gen = torch.Generator().manual_seed(seed)
    zs, za = G.sample_latents(n, gen)
    is_3d = hasattr(G, "pose_sampler")
    written: dict[str, Any] = {"n": n, "seed": seed}
    cols = int(np.ceil(np.sqrt(n)))
    if is_3d:
        az, el, radius, tz = canonical_view(G.pose_sampler)
        target = torch.tensor(G.pose_sampler.target, dtype=torch.float32)
        from anerf.geometry import spherical_to_cartesian

        eye = spherical_to_cartesian(torch.tensor([az]), torch.tensor([el]), radius).float()[0] + target
        view = look_at(eye, target, up=torch.tensor(G.pose_sampler.up, dtype=torch.float32))
        c2w = view.reshape(1, 4, 4).expand(n, 4, 4)
        written["canonical_view"] = {"azimuth_deg": float(np.degrees(az)), "elevation_deg": float(np.degrees(el)),
                                     "radius": radius}
    else:
        c2w = torch.eye(4).expand(n, 4, 4)
    res = render_batch(G, zs, za, c2w, chunk)
    atomic_save_image(out / "identities.png", _to_uint8(image_grid(res["rgb"].numpy(), cols=cols)))
    written["identities"] = str(out / "identities.png")
    if res["depth"] is not None:
        depth = np.stack([depth_to_gray(d) for d in res["depth"].numpy()])
        atomic_save_image(out / "depth.png", _to_uint8(image_grid(depth, cols=cols)))
        written["depth"] = str(out / "depth.png")

    # shape / appearance swap: rows share z_shape, columns share z_app
    m = min(n, 6)
    rows = zs[:m].repeat_interleave(m, 0)
    columns = za[:m].repeat(m, 1)
    swap = render_batch(G, rows, columns, c2w[:1].expand(m * m, 4, 4), chunk)
    atomic_save_image(out / "swap.png", _to_uint8(image_grid(swap["rgb"].numpy(), cols=m)))
    written["swap"] = str(out / "swap.png")

    if is_3d and orbit:
        poses = orbit_poses(frames, radius=radius, elevation=el, azimuth_start=az,
                            target=tuple(G.pose_sampler.target), up=tuple(G.pose_sampler.up)).float()
        tiles = []
        for i in range(n):
            o = render_batch(G, zs[i:i + 1].expand(frames, -1), za[i:i + 1].expand(frames, -1), poses, chunk)["rgb"]
            big = o.numpy().repeat(gif_scale, 1).repeat(gif_scale, 2)
            iio.imwrite(out / f"orbit_{i:02d}.gif", list(_to_uint8(big)), extension=".gif", duration=80, loop=0)
            tiles.append(o.numpy())
        tiles_arr = np.stack(tiles, 1)  # (frames, n, H, W, 3)
        grid_frames = [_to_uint8(image_grid(tiles_arr[f], cols=cols)) for f in range(frames)]
        iio.imwrite(out / "orbits.gif", grid_frames, extension=".gif", duration=80, loop=0)
        atomic_save_image(out / "orbit_strip.png", _to_uint8(image_grid(
            tiles_arr[::max(1, frames // 8)].transpose(1, 0, 2, 3, 4).reshape(-1, *tiles_arr.shape[2:]),
            cols=len(range(0, frames, max(1, frames // 8))))))
        written["orbits"] = str(out / "orbits.gif")
        written["orbit_strip"] = str(out / "orbit_strip.png")
        written["orbit_per_identity"] = [str(out / f"orbit_{i:02d}.gif") for i in range(n)]

    if is_3d and collection is not None and collection.poses is not None:
        k = min(n, len(collection))
        pick = torch.linspace(0, len(collection) - 1, k).round().long()
        fake = render_batch(G, zs[:k], za[:k], collection.poses[pick].float(), chunk)["rgb"].numpy()
        real = collection.images[pick].float().numpy() / 255.0
        pairs = np.stack([real, fake], 1).reshape(-1, *real.shape[1:])
        atomic_save_image(out / "real_poses.png", _to_uint8(image_grid(pairs, cols=min(8, 2 * k))))
        written["real_poses"] = str(out / "real_poses.png")
    if is_3d and mesh_resolution:
        written.update(_write_meshes(G, zs, za, out / "meshes.png", mesh_resolution, cols))
    atomic_write_json(out / "summary.json", written)
    return written


def _write_meshes(G, zs, za, path: Path, resolution: int, cols: int) -> dict[str, Any]:
    """``meshes.png``: each identity's extracted mesh, shaded, from two views side by side (white where
    nothing crosses the level); nothing for generators without a density."""
    from anerf.eval.field_surfaces import generator_surface_fields, has_density
    from anerf.eval.mesh_extraction import EmptyFieldError, extract_mesh
    from anerf.eval.mesh_pictures import mesh_views
    from anerf.viz.image_grid import image_grid

    ok, why = has_density(G)
    if not ok:
        return {"meshes_skipped": why}
    tiles, faces = [], []
    for k in range(zs.shape[0]):
        fields = generator_surface_fields(G, zs[k:k + 1], za[k:k + 1])
        lo, hi = fields.box_min.numpy(), fields.box_max.numpy()
        try:
            mesh = extract_mesh(fields.density, lo, hi, resolution, level=fields.level, colour_fn=fields.colour)
        except EmptyFieldError:
            mesh = None
        faces.append(0 if mesh is None else int(len(mesh.faces)))
        try:
            tiles.append(mesh_views(mesh, lo, hi, size=96, up=tuple(G.pose_sampler.up)))
        except RuntimeError as exc:  # no offscreen GL on this machine: the other pictures stand
            return {"meshes_skipped": f"no offscreen rendering ({exc})"}
    pairs = np.concatenate(tiles)  # (2 n, H, W, 3): identity-major, two views each
    atomic_save_image(path, _to_uint8(image_grid(pairs, cols=2 * min(cols, 4))))
    return {"meshes": str(path), "mesh_resolution": resolution, "mesh_faces": faces}
