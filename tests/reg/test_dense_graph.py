"""registration.dense-graph on a phantom pair: better than the coarse alignment at the
waypoints, deterministic, and honest about branches the patient cloud lacks."""

from __future__ import annotations

import numpy as np
import pytest

from ribpath import DataError
from ribpath.scene import label_names, labelled_points
from ribpath_reg_dense_graph import DenseGraphParams
from ribpath_reg_dense_graph.graph import template_graph
from ribpath_reg_dense_graph.method import run_dense_graph
from tests.reg.conftest import phantom_pair, waypoint_error


@pytest.fixture(scope="module")
def pair():
    return phantom_pair(sides_only=False)


_error = waypoint_error


def test_template_graph_covers_every_branch_evenly(pair) -> None:
    m = pair["moving"]
    g = template_graph(np.asarray(m.points), np.asarray(m.point_data["label"]), label_names(m), 245)
    assert 200 <= len(g.nodes) <= 300
    assert set(g.branch) == {"sternum", "L2", "L3", "L4", "L5", "R2", "R3", "R4", "R5"}
    assert np.isfinite(g.geodesic_mm).all()  # one connected graph
    a, b = g.edges.T
    along = (g.branch[a] == g.branch[b]) & (g.branch[a] != "sternum")
    steps = np.linalg.norm(g.nodes[a[along]] - g.nodes[b[along]], axis=1)
    assert np.median(steps) < 6.0 and np.percentile(steps, 90) < 2 * np.median(steps)


@pytest.fixture(scope="module")
def whole():
    """The patient cloud over the whole of each cartilage, as P_us with the ends that
    transition frames show (the default compounding)."""
    return phantom_pair(sides_only=False, reach=1.0)


def test_dense_graph_beats_the_alignment_where_the_sweep_reached_the_ends(whole) -> None:
    """Both SOM fits leave the sternum's points out: when only the P_ct fit had them, they
    pulled G_ct's medial nodes towards the sternum and not G_us's, and every waypoint moved
    outwards along its cartilages (0.62 of the alignment's error here, against 0.43)."""
    before = _error(whole["initial"], whole)
    after = _error(run_dense_graph(whole, DenseGraphParams(seed=3))["transform"], whole)
    assert after < 0.55 * before and after < 2.0, (before, after)


@pytest.fixture(scope="module")
def sternal_half():
    """A sweep that saw only the sternal 45 % of each cartilage."""
    return phantom_pair(sides_only=False, reach=0.45)


def test_a_sweep_of_the_sternal_half_does_not_squeeze_the_template_into_it(sternal_half) -> None:
    """A sweep that stopped short of the cartilages' lateral ends leaves those ends open: the
    template's branches are cut as long as the sweep saw them, both maps end alike there, and
    the nodes past the cut move as the nearest part the sweep saw does. The dense graph then
    beats the alignment here (0.79 times its error). While those nodes' local fits took in
    only their own kind, which the SOM had drawn into the seen part, it was 0.93 times; with
    the whole template in the P_ct fit, G_us crowded into the part the sweep saw while G_ct
    spread over each whole cartilage, and the waypoints were pulled medially (1.76 times,
    and 2.35 times while unsupported nodes were still best-matching units of the P_us fit)."""
    before = _error(sternal_half["initial"], sternal_half)
    out = run_dense_graph(sternal_half, DenseGraphParams(seed=3))
    after = _error(out["transform"], sternal_half)
    assert after < 0.85 * before, (before, after)


def test_a_sweep_short_of_only_the_tips_leaves_almost_every_node_in(pair) -> None:
    """A sweep that missed only the lateral 15 % of each cartilage is no stopped sweep: at most
    the tip of the longest cartilage is cut, and the nodes left out of the P_us fit are the
    sternum's and a few others."""
    d = run_dense_graph(pair, DenseGraphParams(seed=3))["diagnostics"]
    branch = np.array(d["node_branch"])
    out = set(d["unsupported_nodes"]) - set(np.flatnonzero(branch == "sternum"))
    assert len(out) <= 0.05 * (branch != "sternum").sum(), sorted(out)


def test_dense_graph_beats_the_alignment_and_is_deterministic(pair) -> None:
    """With the lateral 15 % of each cartilage unseen, less so."""
    p = DenseGraphParams(seed=3)
    out = run_dense_graph(pair, p)
    before, after = _error(pair["initial"], pair), _error(out["transform"], pair)
    assert after < 0.8 * before and after < 3.5, (before, after)
    again = run_dense_graph(pair, p)
    assert np.array_equal(np.asarray(again["moved"].points), np.asarray(out["moved"].points))
    assert out["diagnostics"]["unsupported_branches"] == []
    # the moved cloud keeps the template's labels and lands on the patient
    assert "label" in out["moved"].point_data
    assert out["diagnostics"]["residual_mm"] < 2.0


def test_every_fitted_node_stays_on_its_own_cartilage(pair) -> None:
    """The coarse alignment is millimetres off; no branch's nodes may end on the next one."""
    d = run_dense_graph(pair, DenseGraphParams())["diagnostics"]
    f = pair["fixed"]
    lut, labels = label_names(f), np.asarray(f.point_data["label"])
    g_us, branch = np.array(d["g_us"]), np.array(d["node_branch"])
    unsupported = set(d["unsupported_nodes"])
    names = sorted(n for n in lut.values() if n != "sternum")
    dist = np.stack(
        [
            np.linalg.norm(g_us[:, None] - np.asarray(f.points)[labels == k][None], axis=2).min(1)
            for k in [next(v for v, n in lut.items() if n == name) for name in names]
        ],
        axis=1,
    )
    on = np.array([b != "sternum" and i not in unsupported for i, b in enumerate(branch)])
    nearest = np.array(names)[dist.argmin(1)]
    assert (nearest[on] == branch[on]).mean() > 0.97
    # G_ct spans each template branch: the fit to P_ct neither slides a chain along its
    # cartilage nor lets the sternum's points pull it in
    m = pair["moving"]
    m_lut, m_labels = label_names(m), np.asarray(m.point_data["label"])
    g_ct = np.array(d["g_ct"])
    for value, name in m_lut.items():
        if name == "sternum":
            continue
        pts = np.asarray(m.points)[m_labels == value]
        axis = np.linalg.svd(pts - pts.mean(0), full_matrices=False)[2][0]
        t, n = (pts - pts.mean(0)) @ axis, (g_ct[branch == name] - pts.mean(0)) @ axis
        assert np.ptp(n) > 0.5 * np.ptp(t), name
        assert abs(np.median(n) - np.median(t)) < 0.1 * np.ptp(t), name


def _without(pair, names: set[str], cloud: str = "fixed") -> dict:
    """The pair with the points of ``names`` taken out of one cloud (``fixed`` or ``moving``)."""
    f = pair[cloud]
    lut = label_names(f)
    keep = ~np.isin(np.asarray(f.point_data["label"]), [v for v, n in lut.items() if n in names])
    pts = np.asarray(f.points)[keep]
    return {**pair, cloud: labelled_points(pts, np.asarray(f.point_data["label"])[keep], lut)}


def test_missing_branch_and_one_sided_cloud_are_reported(pair) -> None:
    out = run_dense_graph(_without(pair, {"L3"}), DenseGraphParams())
    assert "L3" in out["diagnostics"]["unsupported_branches"]
    one_side = run_dense_graph(_without(pair, {"L2", "L3", "L4", "L5"}), DenseGraphParams())
    assert {"L2", "L3", "L4", "L5"} <= set(one_side["diagnostics"]["unsupported_branches"])


def test_an_unlabelled_template_is_refused(pair) -> None:
    import pyvista as pv

    bare = pv.PolyData(np.asarray(pair["moving"].points))
    with pytest.raises(DataError, match="template cloud's labels"):
        run_dense_graph({**pair, "moving": bare}, DenseGraphParams())
    with pytest.raises(ValueError, match="decay"):
        DenseGraphParams(lr_start=0.1, lr_end=0.5)


def test_a_template_without_a_sternum_in_view_still_registers(pair) -> None:
    """A CT whose field of view ends below the sternum gives branches only: they are fitted
    apart, still better than the alignment (if less so than with the sternum joining them);
    one branch alone is refused by name."""
    bare = _without(pair, {"sternum"}, "moving")
    out = run_dense_graph(bare, DenseGraphParams())
    assert "sternum" not in out["diagnostics"]["node_branch"]
    before, after = _error(pair["initial"], pair), _error(out["transform"], pair)
    assert after < 0.9 * before and after < 3.5, (before, after)
    one = _without(pair, {"sternum", "L3", "L4", "L5", "R2", "R3", "R4", "R5"}, "moving")
    with pytest.raises(DataError, match=r"at least two cartilage branches.*\['L2'\]"):
        run_dense_graph(one, DenseGraphParams())
