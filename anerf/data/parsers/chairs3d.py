"""The 3D Chairs renders (Aubry et al., CVPR 2014): poses from file names, and their camera prior.

Layout: ``rendered_chairs/<model>/renders/image_NNN_pPPP_tTTT_rRRR.png`` with

* ``NNN`` the view index,
* ``PPP`` the elevation (pitch) in degrees above the ground plane,
* ``TTT`` the azimuth (theta) in degrees, stored truncated to whole degrees
  (``t011`` is 360/31 = 11.61 deg); ``snap_to_prior=True`` restores the exact grid value,
* ``RRR`` the camera distance, in the file's (unpublished) units -- every render has ``r096``.

Poses (our conventions: world z up, OpenCV camera axes, camera-to-world): the camera centre is
``d * (cos(el) cos(az), cos(el) sin(az), sin(el))`` -- azimuth measured in the ground plane from
+x towards +y (counter-clockwise seen from above), elevation up from that plane -- and it looks at
the origin with world +z as image up (:func:`~anerf.geometry.look_at.look_at`). Whether the
dataset's azimuth 0 faces the chair's front is a property of the models; ``azimuth_offset_deg``
rotates the whole set.

Camera prior: 31 azimuths ``k * 360 / 31``, ``k = 0..30`` (360 excluded) x 2 elevations (20 and
30 deg), one fixed distance: 62 views per chair. The field of view is not published;
:data:`CHAIRS3D_FOV_DEG` (Blender's default 50 mm lens on a 36 mm sensor) is an assumption to be
calibrated, as is the distance unit (pass ``distance_scale`` to bring ``r096`` to scene units).
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path
from typing import Sequence

import torch

from anerf.data.parsers.errors import DatasetError, DatasetWarning
from anerf.data.parsers.scene import ParsedScene, read_image_size
from anerf.geometry.cameras import Cameras, Intrinsics
from anerf.geometry.chairs3d_poses import CHAIRS3D_DISTANCE, chairs3d_camera_prior, chairs3d_pose

__all__ = [
    "CHAIRS3D_IMAGE_SIZE", "CHAIRS3D_FOV_DEG", "CHAIRS3D_DISTANCE", "parse_chairs3d_filename", "parse_chairs3d",
]

#: Size of the dataset's renders (square).
CHAIRS3D_IMAGE_SIZE = 600
#: Default full field of view in degrees: 2 atan(18 / 50), Blender's default camera (an assumption).
CHAIRS3D_FOV_DEG = math.degrees(2.0 * math.atan(18.0 / 50.0))
_NAME = re.compile(r"image_(\d+)_p(-?\d+)_t(-?\d+)_r(\d+)\.png", re.IGNORECASE)


def parse_chairs3d_filename(name: str) -> tuple[int, float, float, float] | None:
    """``(view_index, elevation_deg, azimuth_deg, distance)`` from ``image_NNN_pPPP_tTTT_rRRR.png``, else ``None``."""
    m = _NAME.fullmatch(name)
    if m is None:
        return None
    return int(m.group(1)), float(m.group(2)), float(m.group(3)), float(m.group(4))


def _model_dirs(root: Path, models: Sequence[str] | None) -> list[Path]:
    if (root / "renders").is_dir():  # a single model folder
        return [root]
    if (root / "rendered_chairs").is_dir():
        root = root / "rendered_chairs"
    if models is None:
        return sorted(d for d in root.iterdir() if (d / "renders").is_dir())
    out = []
    for m in models:
        if not (root / m / "renders").is_dir():
            raise DatasetError(root / m / "renders", "model render folder does not exist")
        out.append(root / m)
    return out


def parse_chairs3d(
    root: str | Path,
    models: Sequence[str] | None = None,
    *,
    fov_deg: float = CHAIRS3D_FOV_DEG,
    image_size: int | tuple[int, int] | None = None,
    distance_scale: float = 1.0,
    azimuth_offset_deg: float = 0.0,
    snap_to_prior: bool = False,
    strict: bool = False,
    dtype: torch.dtype = torch.float32,
) -> ParsedScene:
    """Parse a 3D Chairs tree: one camera per render of every (selected) model.

    Args:
        root: ``rendered_chairs/``, its parent, or a single ``<model>/`` folder.
        models: model folder names to keep (default: all, sorted).
        fov_deg: full field of view (square images), edge to edge; see :data:`CHAIRS3D_FOV_DEG`.
        image_size: camera size ``W`` (square) or ``(W, H)``; default: the first render's size.
            Renders of another size with the same aspect are resized on load.
        distance_scale: multiplies the file names' distance (``r096`` -> ``96 * distance_scale``).
        azimuth_offset_deg: added to every azimuth.
        snap_to_prior: replace the truncated whole-degree azimuths by the exact ``k * 360 / 31``.
        strict: raise on file names that do not match the pattern instead of skipping them.
        dtype: floating dtype of the cameras.

    Returns:
        A :class:`ParsedScene` with ``names`` ``"<model>/<stem>"`` and ``view_data`` holding per view
        ``model`` (list of str), ``view_index`` (list of int) and float64 ``(B,)`` tensors
        ``elevation_deg``, ``azimuth_deg``, ``distance``; ``metadata["models"]`` lists the models.

    Raises:
        DatasetError: no renders, a missing requested model, or (``strict``) a bad file name.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(root, "folder does not exist")
    records: list[tuple[str, Path, int, float, float, float]] = []
    bad: list[Path] = []
    model_dirs = _model_dirs(root, models)
    for mdir in model_dirs:
        for f in sorted((mdir / "renders").iterdir()):
            if f.name.startswith(".") or not f.is_file():
                continue
            parsed = parse_chairs3d_filename(f.name)
            if parsed is None:
                if strict:
                    raise DatasetError(f, "file name does not match image_NNN_pPPP_tTTT_rRRR.png", field="file name")
                bad.append(f)
                continue
            records.append((mdir.name, f, *parsed))
    if bad:
        shown = ", ".join(str(p) for p in bad[:10]) + (f", ... ({len(bad) - 10} more)" if len(bad) > 10 else "")
        warnings.warn(f"{root}: skipped {len(bad)} files whose names do not match "
                      f"image_NNN_pPPP_tTTT_rRRR.png: {shown}", DatasetWarning, stacklevel=2)
    if not records:
        raise DatasetError(root, "no renders named image_NNN_pPPP_tTTT_rRRR.png under <model>/renders/")

    if image_size is None:
        width, height = read_image_size(records[0][1])
    elif isinstance(image_size, int):
        width = height = image_size
    else:
        width, height = image_size

    prior = chairs3d_camera_prior(azimuth_offset_deg=azimuth_offset_deg)
    elevation = torch.tensor([r[3] for r in records], dtype=torch.float64)
    azimuth = torch.tensor([r[4] for r in records], dtype=torch.float64) + azimuth_offset_deg
    if snap_to_prior:
        azimuth = prior.snap_azimuth(azimuth)
    distance = torch.tensor([r[5] for r in records], dtype=torch.float64) * distance_scale
    c2w = chairs3d_pose(elevation, azimuth, distance, dtype=dtype)
    used = {r[0] for r in records}
    intr = Intrinsics.from_fov(math.radians(fov_deg), width, height, batch=len(records), dtype=dtype)
    return ParsedScene(
        cameras=Cameras(intr, c2w),
        image_paths=[r[1] for r in records],
        names=[f"{r[0]}/{r[1].stem}" for r in records],
        source=root,
        metadata={"format": "chairs3d", "models": [d.name for d in model_dirs if d.name in used],
                  "fov_deg": fov_deg, "distance_scale": distance_scale, "skipped_files": bad},
        view_data={"model": [r[0] for r in records], "view_index": [r[2] for r in records],
                   "elevation_deg": elevation, "azimuth_deg": azimuth, "distance": distance},
    )
