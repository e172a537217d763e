"""Image regression of every view the report shows: each is compared with a cached image.

The 3-D view goes through pytest-pyvista's ``verify_image_cache`` (the plotter itself); the
matplotlib views and the plugins' figures are PNG bytes, compared with pyvista's own image
metric against the same cache folder (``tests/host/image_cache``). A view that changes fails;
``pytest --reset_image_cache`` writes new cached images to review and commit.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import pyvista as pv
import SimpleITK as sitk
from PIL import Image

from ribpath.render import views
from ribpath.scene import Node, Sweep, Waypoint, labelled_points
from ribpath.scene import Path as WaypointPath

CACHE = Path(__file__).resolve().parent / "image_cache"
# pyvista's image error (vtkImageDifference, the metric pytest-pyvista uses): 0 for the same
# render here; one waypoint's safe flag flipped scores about 55, the cloud 5 mm off about 480
ERROR = 40.0


def _rgb(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _difference(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        return float("inf")
    return float(pv.compare_images(a, b))


@pytest.fixture
def check_png(request, pytestconfig):
    """Compare a view's PNG with ``image_cache/<name>.png`` (write it on --reset_image_cache)."""

    def check(png: bytes, name: str) -> None:
        cached = CACHE / f"{name}.png"
        if pytestconfig.getoption("reset_image_cache"):
            CACHE.mkdir(exist_ok=True)
            cached.write_bytes(png)
            return
        assert cached.is_file(), f"{cached} is not in the image cache (--reset_image_cache)"
        error = _difference(_rgb(cached.read_bytes()), _rgb(png))
        assert error < ERROR, f"{name}: the view changed (image error {error:.0f} >= {ERROR})"

    return check


def _cloud(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, 600)
    side = np.where(rng.uniform(size=600) < 0.5, -1.0, 1.0)
    return np.column_stack([side * (20 + 60 * t), 80 - 10 * np.sin(3 * t), 40 * t])


def _nodes(seed: int = 0) -> list[Node]:
    pts = _cloud(seed)
    labels = np.where(pts[:, 0] < 0, 1, 2)
    cloud = labelled_points(pts, labels, {1: "L3", 2: "R3"})
    path = WaypointPath(
        [
            Waypoint(f"w{i}", np.array([x, 85.0, 20.0]), "L", "3-4", np.array([0, 1.0, 0]), safe)
            for i, (x, safe) in enumerate([(-40, True), (-10, False), (30, None)])
        ]
    )
    return [
        Node("cartilage_points", "points", cloud, "template"),
        Node("template_waypoints", "path", path, "template"),
    ]


def test_the_3d_view_matches_its_cached_image(verify_image_cache):
    verify_image_cache.error_value = ERROR
    verify_image_cache.warning_value = ERROR / 2
    plotter = views.scene_plotter(_nodes(), title="template frame", size=(480, 360))
    verify_image_cache(plotter)
    plotter.close()


def test_a_changed_view_fails_the_comparison():
    """The check can fail: one waypoint drawn unsafe instead of safe changes the picture."""
    a = _rgb(views.render_3d(_nodes(), size=(480, 360)))
    assert _difference(a, _rgb(views.render_3d(_nodes(), size=(480, 360)))) == 0.0
    flagged = _nodes()
    flagged[1].data.waypoints[0].safe = False
    assert _difference(a, _rgb(views.render_3d(flagged, size=(480, 360)))) > ERROR


def _image(labels: bool) -> sitk.Image:
    z, y, x = np.mgrid[0:24, 0:32, 0:40]
    arr = ((x - 20) ** 2 + (y - 16) ** 2 + (z - 12) ** 2 < 90).astype(np.int16)
    img = sitk.GetImageFromArray(arr if labels else (arr * 900 - 100 + (x * 5)).astype(np.int16))
    img.SetSpacing((1.0, 1.0, 2.0))
    return img


@pytest.mark.parametrize("labels", [False, True], ids=["ct", "labelmap"])
def test_image_slices_match_their_cached_image(check_png, labels):
    check_png(views.image_slices(_image(labels), "volume", labels=labels), f"slices_{labels}")


def _sweep(masks: bool) -> Sweep:
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 255, (6, 60, 80)).astype(np.uint8)
    if masks:
        frames = np.zeros((6, 60, 80), np.uint8)
        frames[:, 20:35, 30:50] = 1
    poses = np.repeat(np.eye(4)[None], 6, axis=0)
    poses[:, 1, 3] = np.arange(6.0)
    return Sweep(frames, poses, np.arange(6.0) / 10, (0.4, 0.4))


@pytest.mark.parametrize("masks", [False, True], ids=["frames", "masks"])
def test_sweep_frames_match_their_cached_image(check_png, masks):
    check_png(views.sweep_frames(_sweep(masks), "sweep", count=4, masks=masks), f"sweep_{masks}")


def test_the_plugins_figures_match_their_cached_images(check_png):
    from ribpath_compound.figures import volume_slices
    from ribpath_ct.figures import overlay_slices
    from ribpath_path.figures import errors_png
    from ribpath_reg_dense_graph.figures import graphs_png
    from ribpath_usseg.figures import overlay_frames

    cloud = pv.PolyData(np.argwhere(sitk.GetArrayFromImage(_image(True)))[:, ::-1] * 1.0)
    check_png(overlay_slices(_image(False), _image(True), cloud), "ct_overlay")
    grey = sitk.Cast(sitk.RescaleIntensity(_image(False)), sitk.sitkUInt8)
    volume = sitk.Compose(grey, sitk.Cast(_image(True) * 255, sitk.sitkUInt8))
    check_png(volume_slices(volume, cloud), "compound_volume")
    table = {"frame_class": ["cartilage", "rib", "cartilage", "background", "sternum", "cartilage"]}
    check_png(overlay_frames(_sweep(False), _sweep(True), table, count=4), "usseg_frames")
    rows = [
        {"id": f"w{i}", "error_mm": 1.0 + i / 2, "safe": [True, False, None][i % 3]}
        | ({"in_window": False} if i == 4 else {})
        for i in range(8)
    ]
    check_png(errors_png(rows), "path_errors")
    pts = _cloud()
    nodes = pts[::60]
    edges = np.array([[i, i + 1] for i in range(len(nodes) - 1)])
    check_png(graphs_png(pts, pts + 2.0, nodes, nodes + 2.0, edges, [3], size=(480, 360)), "graphs")


def test_the_benchmark_box_plot_matches_its_cached_image(check_png):
    from ribpath_cohort.report import box_plot

    rng = np.random.default_rng(4)
    methods = {
        f"{m} ({s})": {
            "method": m,
            "segmentation": s,
            "pairs": [{"per_waypoint_mm": rng.gamma(2.0, k + 1.0, 18).tolist()} for _ in range(3)],
        }
        for k, m in enumerate(["registration.dense-graph", "registration.icp"])
        for s in ("usseg.ground-truth", "usseg.cusnet")
    }
    summary = {
        "methods": methods,
        "ranking": list(methods),
        "segmentations": ["usseg.ground-truth", "usseg.cusnet"],
        "templates": [301],
        "patients": [351, 352, 353],
    }
    check_png(box_plot(summary), "benchmark_box_plot")
