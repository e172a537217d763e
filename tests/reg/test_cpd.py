"""registration.cpd recovers smooth deformations, moves any template point, refuses bad clouds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import pyvista as pv

from ribpath.errors import MethodError
from ribpath.registry import Registry
from ribpath.scene import LinearTransform, Node, Scene

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry(only={"ribpath_reg_cpd"})


def _run(registry, moving, fixed, initial=None, **values):
    method = registry.method("registration.cpd")
    inputs = {"moving": pv.PolyData(moving), "fixed": pv.PolyData(fixed)}
    if initial is not None:
        inputs["initial"] = initial
    out, _ = registry.run_method(method, inputs, registry.make_params(method, values, "t"), "t")
    return out


def _warp(points: np.ndarray) -> np.ndarray:
    return points + 4.0 * np.sin(points[:, [1, 2, 0]] / 35.0)


def test_recovers_a_smooth_deformation_and_moves_any_point(registry):
    rng = np.random.default_rng(0)
    moving = rng.uniform(-60, 60, (1500, 3)) * [1.0, 0.4, 1.0]
    fixed = _warp(moving)
    out = _run(registry, moving, fixed)
    moved = np.asarray(out["moved"].points)
    before = np.linalg.norm(moving - fixed, axis=1).mean()
    after = np.linalg.norm(moved - fixed, axis=1).mean()
    assert after < 0.25 * before
    # a point the fit never saw (a waypoint inside the cloud) moves with the field
    probe = rng.uniform(-40, 40, (20, 3)) * [1.0, 0.4, 1.0]
    assert np.linalg.norm(out["transform"].apply(probe) - _warp(probe), axis=1).mean() < 0.3 * (
        np.linalg.norm(probe - _warp(probe), axis=1).mean()
    )
    assert np.abs(out["transform"].apply(moving) - moved).max() < 0.3  # stored field = fit


def test_clouds_over_max_points_are_fitted_on_every_point(registry):
    """On the face peer data with a coarse level of 400 points, the fine level over all 1,187
    brings every point nearer the fixed surface and its partner than the subsample fit does."""
    from scipy.spatial import cKDTree

    from ribpath_reg_cpd.cpd import cpd_nonrigid, farthest_subsample

    x = np.loadtxt(DATA / "face-x-every20.txt")
    y = np.loadtxt(DATA / "face-y-every20.txt")
    out = _run(registry, x, y, max_points=400)
    moved = np.asarray(out["moved"].points)
    coarse = cpd_nonrigid(
        x[farthest_subsample(x, 400)], y[farthest_subsample(y, 400)], 0.5, tolerance=1e-4
    )
    surface = cKDTree(y)
    assert surface.query(moved)[0].mean() < 0.7 * surface.query(coarse(x))[0].mean()
    row = np.linalg.norm(moved - y, axis=1).mean()
    assert row < 0.8 * np.linalg.norm(coarse(x) - y, axis=1).mean()
    assert np.abs(out["transform"].apply(x) - moved).max() < 0.5  # the stored 8 mm grid: the fit


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_point_of_a_dense_surface_breaks_loose(seed):
    """A dense hilly surface (6,000 points, a coarse level of 600) warped smoothly, every point
    with its partner: the fine level follows the warp at every point. Cut at three sigma, a
    fixed point with no partner that near dropped out, sigma shrank onto ever fewer points and
    the field broke loose (some points millimetres, some metres off)."""
    from ribpath_reg_cpd.cpd import cpd_nonrigid

    rng = np.random.default_rng(seed)
    hills = pv.ParametricRandomHills(
        number_of_hills=12,
        hill_x_variance=3,
        hill_y_variance=3,
        hill_amplitude=2,
        random_seed=seed,
        u_res=100,
        v_res=100,
    )
    points = np.asarray(hills.points, float)
    points = (points - points.mean(0)) * (np.array([217, 161, 125]) / np.ptp(points, 0))
    moving = points[rng.choice(len(points), 6000)] + rng.normal(0, 0.2, (6000, 3))
    fixed = moving + rng.uniform(3, 6, 3) * np.sin(
        moving @ rng.normal(0, 1 / 60, (3, 3)) + rng.uniform(0, 2 * np.pi, 3)
    )
    fit = cpd_nonrigid(moving, fixed, beta=0.5, lam=2.0, tolerance=1e-4, max_points=600)
    error = np.linalg.norm(fit(moving) - fixed, axis=1)
    assert error.mean() < 0.05 * np.linalg.norm(moving - fixed, axis=1).mean()
    assert error.max() < 2.0


def test_an_aligned_start_is_kept(registry):
    """Two long curved arches (as a pair of costal cartilages) against a random half of their
    own points with 0.5 mm noise: the clouds already sit on each other, and CPD must not slide
    the arches along themselves (from a cloud-wide mixture it slid them 3.3 mm)."""
    rng = np.random.default_rng(4)
    t, side = rng.uniform(0, 1, 4000), rng.integers(0, 2, 4000) * 2 - 1
    arches = np.column_stack([side * (20 + 80 * t), -15 * np.sin(np.pi * t), 30 * t**2])
    arches += rng.normal(0, 2.0, arches.shape)
    keep = rng.random(len(arches)) < 0.5
    fixed = arches[keep] + rng.normal(0, 0.5, (keep.sum(), 3))
    moved = np.asarray(_run(registry, arches, fixed)["moved"].points)
    assert np.linalg.norm(moved - arches, axis=1).mean() < 0.5


def test_face_peer_data_error_drops(registry):
    x = np.loadtxt(DATA / "face-x-every20.txt")
    y = np.loadtxt(DATA / "face-y-every20.txt")
    moved = np.asarray(_run(registry, x, y)["moved"].points)
    assert np.linalg.norm(moved - y, axis=1).mean() < 0.5 * np.linalg.norm(x - y, axis=1).mean()


def test_starts_from_the_initial_transform(registry):
    rng = np.random.default_rng(1)
    moving = rng.uniform(-50, 50, (800, 3))
    shift = np.eye(4)
    shift[:3, 3] = [30.0, -10.0, 5.0]
    fixed = _warp(moving) + shift[:3, 3]
    out = _run(registry, moving, fixed, initial=LinearTransform(shift))
    moved = np.asarray(out["moved"].points)
    assert np.linalg.norm(moved - fixed, axis=1).mean() < 1.0


def test_identical_clouds_return_identity_without_iterating(registry):
    pts = np.random.default_rng(2).uniform(-50, 50, (500, 3))
    out = _run(registry, pts, pts)
    assert out["diagnostics"]["iterations"] == 0
    assert np.allclose(out["transform"].apply(pts), pts)


def test_same_input_same_result_and_transform_survives_saving(registry, tmp_path):
    rng = np.random.default_rng(3)
    moving = rng.uniform(-50, 50, (600, 3))
    fixed = _warp(moving)
    a, b = _run(registry, moving, fixed), _run(registry, moving, fixed)
    assert np.array_equal(a["moved"].points, b["moved"].points)
    Scene([Node("transform", "transform", a["transform"], "none", {"from": "t", "to": "p"})]).save(
        tmp_path / "s"
    )
    back = Scene.load(tmp_path / "s").get("transform").data
    assert np.allclose(back.apply(moving), a["transform"].apply(moving), atol=1e-6)


@pytest.mark.parametrize(
    ("moving", "words"),
    [
        (np.zeros((3, 3)), "needs at least 10"),
        (np.full((50, 3), np.nan), "NaN"),
    ],
)
def test_bad_clouds_are_refused(registry, moving, words):
    fixed = np.random.default_rng(4).uniform(-50, 50, (100, 3))
    with pytest.raises(MethodError, match=words):
        _run(registry, moving, fixed)


def test_clouds_in_metres_are_flagged(registry):
    rng = np.random.default_rng(5)
    moving = rng.uniform(-0.05, 0.05, (300, 3))
    with pytest.warns(UserWarning, match="millimetres"):
        out = _run(registry, moving, moving * 1.01)
    assert "millimetres" in out["diagnostics"]["warning"]
