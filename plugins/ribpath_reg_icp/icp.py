"""Rigid ICP with open3d's ``registration_icp``: the code behind ``registration.icp``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import open3d as o3d

from ribpath.scene import LinearTransform, nearest_rigid
from ribpath_reg_icp import IcpParams

reg = o3d.pipelines.registration


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))


def _kernel(p: IcpParams) -> Any:
    kinds = {"tukey": reg.TukeyLoss, "huber": reg.HuberLoss, "cauchy": reg.CauchyLoss}
    return kinds[p.robust_kernel](p.kernel_scale_mm) if p.robust_kernel != "none" else None


def run_icp(inputs: Mapping[str, Any], p: IcpParams) -> dict[str, Any]:
    """Register ``moving`` onto ``fixed`` rigidly, starting from ``initial`` when given.

    ICP pairs each point of its source with the nearest of its target, so the source must be
    the cloud whose every point has a partner: a sweep sees only part of what the template's CT
    shows (not the first cartilage, the sixth only near the sternum, a stretch of the
    sternum). The fixed cloud is therefore fitted onto the moving one, and the fit inverted.
    """
    moving, fixed = inputs["moving"], inputs["fixed"]
    if moving.n_points < 3 or fixed.n_points < 3:
        raise ValueError(
            f"ICP needs at least 3 points per cloud (moving {moving.n_points}, "
            f"fixed {fixed.n_points})"
        )
    # a rigid fit starts from the rigid motion nearest a non-rigid start (a per-side alignment)
    initial = nearest_rigid(inputs.get("initial") or LinearTransform.identity(), moving.points)
    source, target = _cloud(fixed.points), _cloud(moving.points)
    kernel = _kernel(p)
    if p.estimation == "point_to_plane":
        target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(p.normal_radius_mm, 30))
        estimation = reg.TransformationEstimationPointToPlane(*([kernel] if kernel else []))
    else:
        estimation = reg.TransformationEstimationPointToPoint()
        if kernel is not None:
            raise ValueError("robust_kernel needs estimation = point_to_plane in open3d")
    result = reg.registration_icp(
        source,
        target,
        p.max_correspondence_mm,
        initial.inverse().matrix,
        estimation,
        reg.ICPConvergenceCriteria(
            relative_fitness=1e-9, relative_rmse=p.relative_rmse, max_iteration=p.max_iterations
        ),
    )
    if len(result.correspondence_set) == 0:
        raise ValueError(
            f"no point of the fixed cloud came within max_correspondence_mm "
            f"({p.max_correspondence_mm} mm) of the moving cloud: give a starting pose "
            "(--initial) or a larger max_correspondence_mm"
        )
    transform = LinearTransform(np.asarray(result.transformation)).inverse()
    moved = moving.copy()  # keeps labels and other point/field arrays
    moved.points = transform.apply(moving.points)
    return {
        "transform": transform,
        "moved": moved,
        "diagnostics": {
            "iterations": None,  # open3d does not report how many it ran
            "fitness": float(result.fitness),
            "inlier_rmse_mm": float(result.inlier_rmse),
            "correspondences": len(result.correspondence_set),
        },
    }
