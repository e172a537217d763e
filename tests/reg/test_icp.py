"""registration.icp: it is open3d's ICP, so it must give open3d's answer and recover poses."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import pyvista as pv

from ribpath.errors import MethodError
from ribpath.registry import Registry
from ribpath.scene import LinearTransform
from tests.conftest import rotation


@pytest.fixture(scope="module")
def icp():
    reg = Registry(only={"ribpath_reg_icp"}, exclude=set())
    return reg, reg.method("registration.icp", stage="registration")


def _pair(seed: int = 0):
    rng = np.random.default_rng(seed)
    fixed = rng.normal(size=(2000, 3)) * [40, 15, 60]
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation(3, -2, 5), [4, -3, 2]
    moving = LinearTransform(m).inverse().apply(fixed)
    return pv.PolyData(moving), pv.PolyData(fixed), m


def test_recovers_a_small_rigid_motion(icp):
    reg, method = icp
    moving, fixed, truth = _pair()
    out, _ = reg.run_method(method, {"moving": moving, "fixed": fixed}, method.params(), "t")
    assert np.abs(out["transform"].matrix - truth).max() < 1e-3
    assert np.abs(out["moved"].points - fixed.points).max() < 1e-2


def test_matches_open3d_called_directly(icp):
    reg, method = icp
    moving, fixed, _ = _pair(1)
    params = method.params(max_correspondence_mm=10.0, max_iterations=30)
    ours, _ = reg.run_method(method, {"moving": moving, "fixed": fixed}, params, "t")
    r = o3d.pipelines.registration  # the fixed cloud is fitted onto the moving one, inverted
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(fixed.points))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(moving.points))
    theirs = r.registration_icp(
        src,
        dst,
        10.0,
        np.eye(4),
        r.TransformationEstimationPointToPoint(),
        r.ICPConvergenceCriteria(1e-9, 1e-7, 30),
    )
    assert np.allclose(ours["transform"].matrix, np.linalg.inv(theirs.transformation), atol=1e-9)


def test_point_to_plane_with_robust_kernel_and_initial_transform(icp):
    reg, method = icp
    moving, fixed, truth = _pair(2)
    params = method.params(estimation="point_to_plane", robust_kernel="tukey", max_iterations=1)
    initial = LinearTransform(truth)
    out, _ = reg.run_method(
        method, {"moving": moving, "fixed": fixed, "initial": initial}, params, "t"
    )
    assert np.abs(out["transform"].matrix - truth).max() < 1e-2


def test_template_parts_the_sweep_never_saw_do_not_pull_the_fit(icp):
    """The template shows more than the sweep (a longer stretch, an extra level): started at
    the truth, ICP must stay there, since every patient point has its partner."""
    reg, method = icp
    rng = np.random.default_rng(3)
    template = rng.normal(size=(3000, 3)) * [40, 15, 60]
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation(2, 1, -3), [3, 2, -1]
    seen = template[template[:, 2] < 20]  # the sweep covered the lower two thirds only
    fixed = pv.PolyData(LinearTransform(m).apply(seen))
    out, _ = reg.run_method(
        method,
        {"moving": pv.PolyData(template), "fixed": fixed, "initial": LinearTransform(m)},
        method.params(),
        "t",
    )
    assert np.abs(out["transform"].matrix - m).max() < 1e-2
    assert out["diagnostics"]["fitness"] == 1.0


def test_tiny_clouds_are_refused_with_a_clear_error(icp):
    reg, method = icp
    tiny = pv.PolyData(np.eye(3)[:2])
    with pytest.raises(MethodError, match="at least 3 points"):
        reg.run_method(method, {"moving": tiny, "fixed": tiny}, method.params(), "t")
