"""registration.keypoint-graph on a phantom pair whose patient cloud, like P_us, names only
its sides: better than the alignment, deterministic, and it names branches it could not pair."""

from __future__ import annotations

import numpy as np
import pytest

from ribpath import DataError
from ribpath.scene import label_names, labelled_points
from ribpath_reg_keypoint_graph import KeypointParams
from ribpath_reg_keypoint_graph.method import run_keypoint_graph
from tests.reg.conftest import phantom_pair, waypoint_error


@pytest.fixture(scope="module")
def pair():
    return phantom_pair(sides_only=True)


_error = waypoint_error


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
