"""The phantom's anatomy is plausible, its ground truth exact and its files reproducible."""

from __future__ import annotations

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage

from ribpath.errors import ParamsError
from ribpath.geometry import kabsch
from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import label_names
from ribpath_phantom.anatomy import RIBS, SIDES
from ribpath_phantom.method import make_anatomy
from ribpath_phantom.truth import cartilage_surface, tube_grid, waypoints
from tests.conftest import phantom_truth

TISSUE_HU = {  # literature ranges the medians must fall in
    "lung": (-850, -700),
    "fat": (-120, -90),
    "muscle": (40, 60),
    "soft_tissue": (40, 60),
    "liver": (40, 70),
}


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry(only={"ribpath_phantom"})


@pytest.fixture(scope="module")
def template(registry):
    return run_source(registry, "phantom.template", {"seed": 11, "spacing_mm": 2.0})


def test_the_tests_truth_without_a_ct_is_the_templates_own(template):
    """``tests.conftest.phantom_truth``, which the registration and planning tests take for a
    template, holds the same surface and waypoints as the template the method makes."""
    truth = phantom_truth(11)
    ours, theirs = (s.get("gt_cartilage_surface").data for s in (truth, template))
    assert np.array_equal(ours.points, theirs.points)
    assert np.array_equal(ours.point_data["label"], theirs.point_data["label"])
    assert label_names(ours) == label_names(theirs)
    a, b = (s.get("gt_waypoints").data for s in (truth, template))
    assert [w.id for w in a.waypoints] == [w.id for w in b.waypoints]
    assert np.array_equal(a.positions, b.positions)


def _arrays(scene):
    ct, labels = scene.get("ct").data, scene.get("gt_labels").data
    names = {int(k): v for k, v in scene.get("gt_labels").meta["labels"].items()}
    return sitk.GetArrayFromImage(ct), sitk.GetArrayFromImage(labels), names


def test_every_label_is_present_and_hu_medians_are_in_tissue_ranges(template):
    ct, labels, names = _arrays(template)
    assert template.get("ct").data.GetPixelID() == sitk.sitkInt16
    value = {v: k for k, v in names.items()}
    for name, k in value.items():
        assert (labels == k).sum() > 0, f"label {name} is empty"
    for name, (lo, hi) in TISSUE_HU.items():
        assert lo <= np.median(ct[labels == value[name]]) <= hi, name
    cartilage = np.isin(labels, [k for n, k in value.items() if n.startswith("cartilage_")])
    ribs = np.isin(labels, [k for n, k in value.items() if n.startswith("rib_")])
    assert 60 <= np.median(ct[cartilage]) <= 150
    assert 200 <= np.median(ct[ribs]) <= 1500
    assert np.median(ct[labels == 0]) < -950  # air around the body


def test_every_cartilage_touches_its_rib_and_the_sternum_or_the_cartilage_above(template):
    _, labels, names = _arrays(template)
    value = {v: k for k, v in names.items()}
    for side in SIDES:
        for k in RIBS:
            grown = ndimage.binary_dilation(labels == value[f"cartilage_{side}{k}"], iterations=1)
            assert np.any(labels[grown] == value[f"rib_{side}{k}"]), f"{side}{k} rib"
            medial = "sternum" if k <= 7 else f"cartilage_{side}{k - 1}"
            assert np.any(labels[grown] == value[medial]), f"{side}{k} {medial}"


def _min_gap(a, b) -> float:
    pts, _, _ = tube_grid(a, 200, 24)
    e, _, _ = b.locate(pts)
    return float(e.min())


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ribs_do_not_intersect_and_intercostal_gaps_are_positive(seed):
    anatomy = make_anatomy(seed)
    t = anatomy.tubes
    for side in SIDES:
        for k in RIBS[:-1]:
            assert _min_gap(t[f"rib_{side}{k}"], t[f"rib_{side}{k + 1}"]) > 1.0
        for k in range(1, 6):
            gap = _min_gap(t[f"cartilage_{side}{k}"], t[f"cartilage_{side}{k + 1}"])
            assert gap > 0.5, f"cartilages {side}{k}/{k + 1} touch"


def test_waypoints_sit_in_soft_tissue_between_their_two_cartilages(template):
    path = template.get("gt_waypoints").data
    assert len(path.waypoints) == 18
    assert sorted({w.space for w in path.waypoints}) == ["2-3", "3-4", "4-5"]
    labels = template.get("gt_labels").data
    names = {int(k): v for k, v in template.get("gt_labels").meta["labels"].items()}
    surface = template.get("gt_cartilage_surface").data
    surf_names = label_names(surface)
    for w in path.waypoints:
        idx = labels.TransformPhysicalPointToIndex(tuple(w.position))
        assert names[labels[idx]] in ("muscle", "soft_tissue"), w.id
        d = np.linalg.norm(surface.points - w.position, axis=1)
        nearest = {}
        for value, name in surf_names.items():
            nearest[name] = d[surface.point_data["label"] == value].min()
        upper, lower = w.space.split("-")
        two = sorted(nearest, key=nearest.get)[:2]
        assert set(two) == {f"{w.side}{upper}", f"{w.side}{lower}"}, (w.id, two)
        assert min(nearest.values()) > 1.0


def test_same_seed_same_bytes_and_different_seeds_different_anatomy(registry, tmp_path):
    values = {"seed": 5, "spacing_mm": 3.0}
    for name in ("a", "b"):
        run_source(registry, "phantom.template", values).save(tmp_path / name)
    for f in sorted((tmp_path / "a").iterdir()):
        if f.name != "scene.json":  # the manifest records run times
            assert f.read_bytes() == (tmp_path / "b" / f.name).read_bytes(), f.name
    a = make_anatomy(5)
    b = make_anatomy(6)
    pa = cartilage_surface(a, np.eye(4)).points
    pb = cartilage_surface(b, np.eye(4)).points
    assert np.linalg.norm(pa - pb, axis=1).mean() > 3.0


def test_patient_is_the_same_person_at_a_rigid_pose(registry):
    patient = run_source(registry, "phantom.patient", {"seed": 7, "frames": 0})
    flat_pose = {"seed": 7, "tilt_deg": 0, "yaw_deg": 0, "frames": 0}
    same = run_source(registry, "phantom.patient", flat_pose)
    body = cartilage_surface(make_anatomy(7), np.eye(4)).points
    posed = patient.get("gt_cartilage_surface").data.points
    fit = kabsch(body, posed)
    moved = body @ fit[:3, :3].T + fit[:3, 3]
    assert np.abs(moved - posed).max() < 1e-6
    # supine: the body's anterior (-y) looks up (+z) to within the tilt
    up = fit[:3, :3] @ np.array([0, -1.0, 0])
    assert np.degrees(np.arccos(up[2])) <= 15 * np.sqrt(2) + 1e-6
    flat = same.get("gt_anatomy").data["pose"]
    assert np.allclose(np.array(flat)[:3, :3] @ [0, -1.0, 0], [0, 0, 1])
    assert patient.get("gt_anatomy").data["pose"] != flat


def test_rigid_alignment_alone_leaves_errors_of_several_mm():
    errors = []
    for pair in range(6):
        a, b = make_anatomy(100 + 2 * pair), make_anatomy(101 + 2 * pair)
        fit = kabsch(cartilage_surface(a, np.eye(4)).points, cartilage_surface(b, np.eye(4)).points)
        wa, wb = waypoints(a, np.eye(4)).positions, waypoints(b, np.eye(4)).positions
        moved = wa @ fit[:3, :3].T + fit[:3, 3]
        errors.append(np.linalg.norm(moved - wb, axis=1).mean())
    assert np.mean(errors) >= 4.0


def test_zero_variation_gives_the_mean_anatomy():
    a = make_anatomy(1, variation=0, deformation_mm=0)
    b = make_anatomy(2, variation=0, deformation_mm=0)
    for name in ("cartilage_L4", "rib_R6", "sternum"):
        assert np.allclose(a.tubes[name].centre, b.tubes[name].centre)


@pytest.mark.parametrize(
    ("values", "word"),
    [({"spacing_mm": 0.0}, "spacing_mm"), ({"variation": -1}, "variation"), ({"tilt": 3}, "tilt")],
)
def test_bad_parameters_are_refused_by_name(registry, values, word):
    with pytest.raises(ParamsError, match=word):
        run_source(registry, "phantom.patient", {"seed": 1, **values})
