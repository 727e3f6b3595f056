"""Camera geometry: pinhole cameras, conventions, look-at, pose samplers, camera paths, rays, bounds.

Depends on torch and kornia only; never imports :mod:`anerf.data` or :mod:`anerf.models`.

Conventions (each tested in ``tests/geometry``):

* camera axes are OpenCV's: x right, y down, z forward; Blender/LLFF/pyrender (OpenGL: y up,
  z back) are converted at the edges with :func:`opengl_to_opencv` / :func:`opencv_to_opengl`;
* poses are camera-to-world ``(B, 4, 4)``;
* pixel ``(i, j)`` has its centre at ``(u, v) = (i, j)``; a centred principal point is
  ``((W - 1) / 2, (H - 1) / 2)``; resizing by ``s`` maps ``c -> s (c + 0.5) - 0.5``;
* world: right-handed, z up for object collections; azimuth from +x towards +y, elevation
  above the xy plane;
* rays have unit directions; ``z_scale`` converts distance along a ray to camera z-depth.
"""

from anerf.geometry.bounds import intersect_aabb, intersect_sphere, ndc_box, rays_with_aabb_bounds, rays_with_sphere_bounds
from anerf.geometry.visual_hull import box_of_cells, pixels_seeing_cells, visual_hull
from anerf.geometry.cameras import Cameras, Intrinsics, focal_from_fov, fov_from_focal, pixel_footprint
from anerf.geometry.conventions import (
    camera_to_world,
    check_poses,
    invert_pose,
    opencv_to_opengl,
    opengl_to_opencv,
    pose_error,
    pose_from_rotation_translation,
    pose_to_se3,
    se3_to_pose,
    world_to_camera,
)
from anerf.geometry.chairs3d_poses import (
    CHAIRS3D_DISTANCE,
    Chairs3DCameraPrior,
    Chairs3DPriorSampler,
    chairs3d_camera_prior,
    chairs3d_pose,
)
from anerf.geometry.look_at import look_at
from anerf.geometry.camera_paths import average_pose, llff_spiral_path, optical_axes_focus, orbit_poses, spiral_poses
from anerf.geometry.poses import (
    GaussianSampler,
    GRAFPriorSampler,
    HemisphereSampler,
    PoseSampler,
    RangeSampler,
    SphereSampler,
    available_pose_samplers,
    canonical_view,
    make_pose_sampler,
    register_pose_sampler,
    unregister_pose_sampler,
    sample_gaussian,
    sample_graf_prior,
    sample_hemisphere,
    sample_radius,
    sample_ranges,
    sample_sphere,
)
from anerf.geometry.spherical import pose_angles, poses_looking_at, spherical_to_cartesian
from anerf.geometry.rays import (
    RayBundle,
    ndc_rays,
    patch_grid_for_size,
    patch_grid_to_pixels,
    pixel_grid,
    random_pixels,
    rays_from_cameras,
    rays_from_intrinsics,
    sample_image_patches,
    sample_image_pixels,
    sample_patch_grid,
)

__all__ = [
    # cameras
    "Cameras", "Intrinsics", "focal_from_fov", "fov_from_focal", "pixel_footprint",
    # conventions
    "camera_to_world", "check_poses", "invert_pose", "opencv_to_opengl", "opengl_to_opencv", "pose_error",
    "pose_from_rotation_translation", "pose_to_se3", "se3_to_pose", "world_to_camera", "look_at",
    # pose samplers
    "PoseSampler", "SphereSampler", "HemisphereSampler", "RangeSampler", "GaussianSampler", "GRAFPriorSampler",
    "available_pose_samplers", "make_pose_sampler", "register_pose_sampler", "unregister_pose_sampler",
    "canonical_view", "sample_gaussian", "sample_graf_prior", "sample_hemisphere", "sample_radius", "sample_ranges",
    "sample_sphere",
    # spherical coordinates
    "pose_angles", "poses_looking_at", "spherical_to_cartesian",
    # camera paths
    "average_pose", "optical_axes_focus", "llff_spiral_path", "orbit_poses", "spiral_poses",
    # the 3D Chairs camera prior
    "CHAIRS3D_DISTANCE", "Chairs3DCameraPrior", "Chairs3DPriorSampler", "chairs3d_camera_prior", "chairs3d_pose",
    # rays
    "RayBundle", "ndc_rays", "patch_grid_for_size", "patch_grid_to_pixels", "pixel_grid", "random_pixels", "rays_from_cameras",
    "rays_from_intrinsics", "sample_image_patches", "sample_image_pixels", "sample_patch_grid",
    # bounds
    "intersect_aabb", "intersect_sphere", "ndc_box", "rays_with_aabb_bounds", "rays_with_sphere_bounds",
    "box_of_cells", "pixels_seeing_cells", "visual_hull",
]

# Every built-in pose sampler is registered when the package loads: those of poses.py there, the
# 3D Chairs prior (its own module, it imports poses.py) here -- no caller imports a module for this.
register_pose_sampler("chairs3d", Chairs3DPriorSampler)
