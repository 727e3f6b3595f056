"""Pictures of camera poses: frustums in three views, coverage histograms, look-at error.

Used by ``tools/view_poses.py`` and ``anerf demo`` to sanity-check a dataset's cameras or a
pose sampler before any training: are the cameras where they should be, do they look at the
object, is the upper hemisphere covered evenly?
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from anerf.geometry.cameras import Cameras  # noqa: E402
from anerf.geometry.spherical import pose_angles  # noqa: E402

__all__ = ["frustum_corners", "frustum_segments", "look_at_error", "plot_poses", "export_poses_glb"]

# (horizontal axis, vertical axis, label) of the three orthographic views (z up world)
_VIEWS = ((0, 1, "top (x, y)"), (0, 2, "front (x, z)"), (1, 2, "side (y, z)"))


def frustum_corners(cameras: Cameras, depth: float) -> torch.Tensor:
    """World positions of each camera's image corners at z-depth ``depth``.

    Returns:
        ``(B, 4, 3)`` corners in the order top-left, top-right, bottom-right, bottom-left.
    """
    intr = cameras.intrinsics
    w, h = intr.width, intr.height
    u = torch.tensor([-0.5, w - 0.5, w - 0.5, -0.5], dtype=cameras.c2w.dtype)
    v = torch.tensor([-0.5, -0.5, h - 0.5, h - 0.5], dtype=cameras.c2w.dtype)
    x = (u[None] - intr.cx[:, None]) / intr.fx[:, None] * depth
    y = (v[None] - intr.cy[:, None]) / intr.fy[:, None] * depth
    cam = torch.stack([x, y, torch.full_like(x, depth)], -1)  # (B, 4, 3)
    return (cameras.c2w[:, None, :3, :3] @ cam[..., None])[..., 0] + cameras.c2w[:, None, :3, 3]


def look_at_error(cameras: Cameras, center: torch.Tensor | tuple[float, float, float] = (0.0, 0.0, 0.0)) -> torch.Tensor:
    """Distance from ``center`` to each camera's optical axis (a line), ``(B,)``.

    Points behind the camera count too: a camera facing away gets its distance to the centre.
    """
    c = torch.as_tensor(center, dtype=cameras.c2w.dtype)
    rel = c - cameras.centers
    axis = cameras.optical_axes
    along = (rel * axis).sum(-1)
    perp = (rel - along[:, None] * axis).norm(dim=-1)
    return torch.where(along > 0, perp, rel.norm(dim=-1))


def _bbox_edges(lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(corners[i] != corners[j]) == 1:
                edges.append((corners[i], corners[j]))
    return edges


def plot_poses(
    cameras: Cameras,
    out_path: str | Path,
    center: tuple[float, float, float] = (0.0, 0.0, 0.0),
    bbox: tuple[np.ndarray, np.ndarray] | None = None,
    points: np.ndarray | None = None,
    title: str = "",
    max_cameras: int = 400,
    frustum_depth: float | None = None,
) -> dict:
    """Draw camera frustums (with up vectors) in three views plus coverage histograms.

    Args:
        cameras: the cameras to draw (OpenCV axes, z-up world assumed for the angle plots).
        out_path: PNG file to write.
        center: the scene centre the cameras should look at.
        bbox: optional ``(lo (3,), hi (3,))`` box drawn as a wireframe (the object's bounds).
        points: optional ``(P, 3)`` points (mesh vertices) drawn as a light scatter.
        title: figure title.
        max_cameras: draw at most this many frustums (evenly strided); histograms use all.
        frustum_depth: frustum length; default 15% of the median camera distance.

    Returns:
        Summary statistics: number of cameras, radius range, elevation range, look-at error
        median and max.
    """
    cameras = cameras.to(torch.float64)
    azimuth, elevation, radius = (a.numpy() for a in pose_angles(cameras.c2w, target=center))
    azimuth, elevation = np.degrees(azimuth), np.degrees(elevation)
    err = look_at_error(cameras, center).numpy()
    depth = frustum_depth or 0.15 * float(np.median(radius)) if len(cameras) else 1.0
    stride = max(1, len(cameras) // max_cameras)
    shown = cameras[torch.arange(0, len(cameras), stride)]
    corners = frustum_corners(shown, depth).numpy()
    centers = shown.centers.numpy()
    ups = (-shown.c2w[:, :3, 1]).numpy()  # image up is -y in OpenCV axes

    fig, axes = plt.subplots(2, 3, figsize=(15, 9.5))
    for ax, (i, j, label) in zip(axes[0], _VIEWS):
        if points is not None and len(points):
            pts = points[np.linspace(0, len(points) - 1, min(len(points), 4000)).astype(int)]
            ax.scatter(pts[:, i], pts[:, j], s=0.3, c="0.6", alpha=0.5, linewidths=0)
        if bbox is not None:
            for a, b in _bbox_edges(np.asarray(bbox[0]), np.asarray(bbox[1])):
                ax.plot([a[i], b[i]], [a[j], b[j]], color="0.3", lw=0.8)
        for k in range(len(shown)):
            c, q = centers[k], corners[k]
            for m in range(4):
                ax.plot([c[i], q[m, i]], [c[j], q[m, j]], color="tab:blue", lw=0.4, alpha=0.7)
            loop = np.vstack([q, q[:1]])
            ax.plot(loop[:, i], loop[:, j], color="tab:blue", lw=0.5, alpha=0.8)
            # the up vector from the top edge's midpoint: a flipped camera shows at a glance
            top = 0.5 * (q[0] + q[1])
            tip = top + ups[k] * depth * 0.5
            ax.plot([top[i], tip[i]], [top[j], tip[j]], color="tab:red", lw=0.7)
        ax.scatter([center[i]], [center[j]], marker="+", c="k", s=60)
        ax.set_title(label)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)

    axes[1, 0].hist(azimuth, bins=36, range=(-180, 180), color="tab:blue", alpha=0.8)
    axes[1, 0].set_title("azimuth (deg, from +x towards +y)")
    axes[1, 0].set_xlim(-180, 180)
    axes[1, 1].hist(elevation, bins=36, range=(-90, 90), color="tab:green", alpha=0.8, density=True,
                    label="cameras")
    # reference: elevation density of cameras uniform in area over the band they cover,
    # cos(e) / (sin(e_max) - sin(e_min)) per radian
    if len(elevation):
        lo, hi = np.radians(elevation.min()), np.radians(elevation.max())
        e = np.linspace(lo, hi, 181)
        band = max(np.sin(hi) - np.sin(lo), 1e-9)
        axes[1, 1].plot(np.degrees(e), np.cos(e) / band * np.pi / 180, "k--", lw=1,
                        label="uniform in area over that band")
    axes[1, 1].set_title("elevation (deg above the xy plane)")
    axes[1, 1].legend(fontsize=8)
    axes[1, 1].set_xlim(-90, 90)
    scale = float(np.median(radius)) if len(radius) else 1.0
    axes[1, 2].hist(err, bins=40, color="tab:orange", alpha=0.8)
    axes[1, 2].set_title(f"look-at error: optical axis to centre (median radius {scale:.3g})")
    axes[1, 2].set_xlabel("distance")
    stats = {
        "cameras": len(cameras),
        "radius_min": float(radius.min()) if len(radius) else None,
        "radius_max": float(radius.max()) if len(radius) else None,
        "elevation_min_deg": float(elevation.min()) if len(elevation) else None,
        "elevation_max_deg": float(elevation.max()) if len(elevation) else None,
        "look_at_error_median": float(np.median(err)) if len(err) else None,
        "look_at_error_max": float(err.max()) if len(err) else None,
    }
    fig.suptitle(f"{title}  ({len(cameras)} cameras, {len(shown)} drawn; red: image up)")
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return stats


def frustum_segments(cameras: Cameras, depth: float) -> np.ndarray:
    """Line segments of each camera's frustum and its image-up tick, ``(B * 9, 2, 3)``."""
    corners = frustum_corners(cameras, depth).double().numpy()  # (B, 4, 3)
    centers = cameras.centers.double().numpy()
    ups = (-cameras.c2w[:, :3, 1]).double().numpy()
    segs = []
    for c, q, up in zip(centers, corners, ups):
        segs += [(c, q[m]) for m in range(4)] + [(q[m], q[(m + 1) % 4]) for m in range(4)]
        top = 0.5 * (q[0] + q[1])
        segs.append((top, top + up * depth * 0.5))
    return np.asarray(segs, dtype=np.float64).reshape(-1, 2, 3)


def export_poses_glb(cameras: Cameras, out_path: str | Path, mesh=None, frustum_depth: float | None = None) -> Path:
    """Write the camera frustums (and optionally a ``trimesh`` mesh) as a GLB for interactive viewing."""
    import trimesh

    cameras = cameras.to(torch.float64)
    radius = cameras.centers.norm(dim=-1)
    depth = frustum_depth or (0.15 * float(radius.median()) if len(cameras) else 1.0)
    scene = trimesh.Scene()
    if len(cameras):
        scene.add_geometry(trimesh.load_path(frustum_segments(cameras, depth)), geom_name="cameras")
    if mesh is not None:
        scene.add_geometry(mesh, geom_name="mesh")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_bytes(scene.export(file_type="glb"))
    return out_path
