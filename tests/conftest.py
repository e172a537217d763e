"""Shared fixtures: small scenes with one node of every kind."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
import pyvista as pv
import SimpleITK as sitk

from ribpath.scene import (
    DisplacementFieldTransform,
    LinearTransform,
    Node,
    Path,
    Scene,
    Sweep,
    Waypoint,
    labelled_points,
)


def rotation(ax: float, ay: float, az: float) -> np.ndarray:
    """Rotation matrix from Euler angles in degrees (x, then y, then z)."""
    a, b, c = np.radians([ax, ay, az])
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def phantom_truth(seed: int) -> Scene:
    """Phantom template ``seed``'s ground truth as ``phantom.template`` makes it (the true
    cartilage surface and the 18 waypoints, in the body frame) without its CT: the tests of
    registration and planning never read the CT, which takes most of a template's time."""
    from ribpath_phantom.method import make_anatomy
    from ribpath_phantom.truth import cartilage_surface, waypoints

    anatomy, pose = make_anatomy(seed), np.eye(4)
    return Scene(
        [
            Node("gt_cartilage_surface", "points", cartilage_surface(anatomy, pose), "template"),
            Node("gt_waypoints", "path", waypoints(anatomy, pose), "template"),
        ]
    )


def make_sweep(n: int = 5, seed: int = 0) -> Sweep:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        poses[i, :3, :3] = rotation(90, 0, 10 * i)
        poses[i, :3, 3] = [i * 1.5, 20.0, 30.0]
    frames = rng.integers(0, 255, size=(n, 24, 32), dtype=np.uint8)
    spaces = tuple("2-3" if i < n // 2 else "" for i in range(n))  # a lateral line, then not
    meta = {"ImageToProbe": "1 0 0 0"}
    return Sweep(
        frames, poses, np.arange(n) / 30.0, (0.12, 0.15), meta, {"IntercostalSpace": spaces}
    )


def make_scene(seed: int = 0) -> Scene:
    """A scene with one node of every kind, in template and patient frames."""
    rng = np.random.default_rng(seed)
    ct = sitk.GetImageFromArray(rng.integers(-1000, 1500, size=(12, 14, 16)).astype(np.int16))
    ct.SetSpacing((1.0, 1.5, 2.0))
    ct.SetOrigin((-10.0, 5.0, 7.5))
    labels = sitk.GetImageFromArray((rng.random((12, 14, 16)) > 0.7).astype(np.uint8) * 3)
    labels.CopyInformation(ct)
    pts = rng.normal(size=(200, 3)) * [40, 10, 60] + [0, -80, 0] + seed * 5
    cloud = labelled_points(pts, np.arange(200) % 3, {0: "sternum", 1: "L2", 2: "R2"})
    sphere = pv.Sphere(radius=20 + seed, theta_resolution=12, phi_resolution=12)
    rigid = np.eye(4)
    rigid[:3, :3], rigid[:3, 3] = rotation(5, -3, 20), [10, -4, 2]
    field = DisplacementFieldTransform.from_function(
        lambda p: p + np.sin(p / 30.0),
        [-50, -50, -50],
        [50, 50, 50],
        10.0,
        native={"alpha": np.array([1.0, 2.0])},
    )
    path = Path(
        [
            Waypoint(
                f"L{i}", rng.normal(size=3) * 20, "L", "2-3", np.array([1.0, 0, 0]), True, {"k": i}
            )
            for i in range(4)
        ]
    )
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [seed, 1])
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return Scene(
        [
            Node("ct", "image", ct, "template"),
            Node("ct_labels", "labelmap", labels, "template", {"labels": {"3": "cartilage"}}),
            Node("cartilage_points", "points", cloud, "template"),
            Node("bone_mesh", "mesh", sphere, "template"),
            Node("sweep", "sweep", make_sweep(seed=seed), "patient"),
            Node("alignment", "transform", LinearTransform(rigid), "none", {"rigid": True}),
            Node("transform", "transform", field, "none"),
            Node("template_waypoints", "path", path, "template"),
            Node("evaluation", "table", {"path_error_mm": {"mean": 1.5}, "n": 3}),
            Node("plot", "figure", buf.getvalue()),
        ]
    )


@pytest.fixture
def scene() -> Scene:
    return make_scene()
