"""registration.keypoint-graph on a phantom pair whose patient cloud, like P_us, names only
its sides: better than the alignment, deterministic, and it names branches it could not pair."""

from __future__ import annotations

import numpy as np
import pytest

from ribpath import DataError
from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import label_names, labelled_points
from ribpath_reg_keypoint_graph import KeypointParams, run_keypoint_graph


@pytest.fixture(scope="module")
def pair():
    reg = Registry(only=["ribpath_phantom", "ribpath_align"])
    template = run_source(reg, "phantom.template", {"seed": 700, "spacing_mm": 4.0})
    patient = run_source(reg, "phantom.patient", {"seed": 701, "frames": 0})
    surface = patient.get("gt_cartilage_surface").data
    rng = np.random.default_rng(0)
    names = label_names(surface)
    labels = np.asarray(surface.point_data["label"])
    keep = (np.asarray(surface.point_data["fraction"]) < 0.85) & (
        rng.random(surface.n_points) < 0.5
    )
    side = np.array([{"L": 1, "R": 2}.get(names[v][0], 3) for v in labels[keep]])
    pts = np.asarray(surface.points)[keep] + rng.normal(0, 0.5, (keep.sum(), 3))
    fixed = labelled_points(pts, side, {1: "left", 2: "right", 3: "sternum"})
    moving = template.get("gt_cartilage_surface").data
    align = reg.method("alignment.sternum-pca")
    initial, _ = reg.run_method(
        align, {"moving": moving, "fixed": fixed}, reg.make_params(align, {}, "t"), "t"
    )
    return {
        "moving": moving,
        "fixed": fixed,
        "initial": initial["transform"],
        "wp_t": template.get("gt_waypoints").data.positions,
        "wp_p": patient.get("gt_waypoints").data.positions,
    }


def _error(transform, pair) -> float:
    return float(np.linalg.norm(transform.apply(pair["wp_t"]) - pair["wp_p"], axis=1).mean())


def test_keypoint_graph_beats_the_alignment_and_is_deterministic(pair) -> None:
    out = run_keypoint_graph(pair, KeypointParams())
    before, after = _error(pair["initial"], pair), _error(out["transform"], pair)
    assert after < 0.9 * before, (before, after)
    assert set(out["diagnostics"]["branches"]) == {f"{s}{k}" for s in "LR" for k in (2, 3, 4, 5)}
    assert out["diagnostics"]["unsupported_branches"] == []
    again = run_keypoint_graph(pair, KeypointParams())
    assert np.array_equal(np.asarray(again["moved"].points), np.asarray(out["moved"].points))


def test_a_branch_missing_from_the_patient_is_named(pair) -> None:
    f = pair["fixed"]
    moved = pair["initial"].apply(np.asarray(pair["moving"].points))
    lab = np.asarray(pair["moving"].point_data["label"])
    l3 = moved[lab == {n: v for v, n in label_names(pair["moving"]).items()}["L3"]]
    from scipy.spatial import cKDTree

    far = cKDTree(l3).query(np.asarray(f.points))[0] > 6.0
    fixed = labelled_points(
        np.asarray(f.points)[far], np.asarray(f.point_data["label"])[far], label_names(f)
    )
    out = run_keypoint_graph({**pair, "fixed": fixed}, KeypointParams())
    assert "L3" in out["diagnostics"]["unsupported_branches"]


def test_an_unlabelled_patient_cloud_is_refused(pair) -> None:
    import pyvista as pv

    with pytest.raises(DataError, match="fixed: the keypoint graph needs a labelled cloud"):
        run_keypoint_graph(
            {**pair, "fixed": pv.PolyData(np.asarray(pair["fixed"].points))}, KeypointParams()
        )
