"""ct.threshold finds cartilages 2-5 and the sternum in a CT, numbers them, and refuses bad CTs."""

from __future__ import annotations

import numpy as np
import pytest
import SimpleITK as sitk

from ribpath.errors import MethodError
from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import attach_label_names, label_names

EXPECTED = {"L2", "L3", "L4", "L5", "R2", "R3", "R4", "R5", "sternum"}
NEIGHBOURS = {"L1", "L6", "R1", "R6"}  # imaged by a sweep over 2-5 as well


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry(only={"ribpath_phantom", "ribpath_ct"})


def _run(registry, scene, ct=None, **values):
    method = registry.method("ct.threshold")
    gt = scene.get("gt_labels")
    inputs = {
        "ct": scene.get("ct").data if ct is None else ct,
        "gt_labels": attach_label_names(gt.data, gt.meta["labels"]),
        "gt_cartilage_surface": scene.get("gt_cartilage_surface").data,
    }
    out, _ = registry.run_method(method, inputs, registry.make_params(method, values, "t"), "t")
    return out


@pytest.fixture(scope="module")
def template(registry):
    return run_source(registry, "phantom.template", {"seed": 31})


@pytest.fixture(scope="module")
def extracted(registry, template):
    return _run(registry, template)


def test_cartilages_match_the_phantom_at_1mm(extracted):
    m = extracted["metrics"]
    assert m["cartilages_found"] == 8
    assert m["dice_cartilage"] >= 0.90
    assert m["branch_labels_correct"] == 1.0
    assert m["chamfer_mm"] <= 0.5
    cloud = extracted["cartilage_points"]
    assert set(label_names(cloud).values()) == EXPECTED | NEIGHBOURS
    assert extracted["bone_mesh"].n_faces > 1000


def test_left_and_right_are_anatomical(extracted, template):
    cloud = extracted["cartilage_points"]
    names = label_names(cloud)
    sternum = {n: v for v, n in names.items()}["sternum"]
    sternum_x = cloud.points[cloud.point_data["label"] == sternum][:, 0].mean()
    for value, name in names.items():
        if name != "sternum":
            x = cloud.points[cloud.point_data["label"] == value][:, 0].mean()
            assert (x > sternum_x) == (name[0] == "L"), name  # LPS: +x is the patient's left


def test_the_cloud_is_the_face_a_probe_on_the_chest_sees(extracted, template):
    from scipy.spatial import cKDTree

    from ribpath_ct.extract import facing_part

    cloud, truth = extracted["cartilage_points"], template.get("gt_cartilage_surface").data
    front = facing_part(truth, np.array([0.0, -1.0, 0.0]), 75.0)  # LPS: anterior is -y
    names = label_names(cloud)
    branches = np.isin(cloud.point_data["label"], [v for v, n in names.items() if n[1] in "2345"])
    _, nearest = cKDTree(truth.points).query(cloud.points[branches])
    assert front[nearest].mean() > 0.95
    assert front.mean() < 0.5  # while most of the true surface faces elsewhere


def test_any_direction_matrix_gives_the_same_cartilages(registry, template, extracted):
    turned = sitk.DICOMOrient(template.get("ct").data, "RAI")
    assert turned.GetDirection() != template.get("ct").data.GetDirection()
    out = _run(registry, template, ct=turned)
    assert out["metrics"]["branch_labels_correct"] == 1.0
    assert out["metrics"]["dice_cartilage"] >= 0.88


def test_cartilages_fused_at_the_sternum_part_along_their_own_tubes(registry):
    """Where cartilages 5, 6 and 7 crowd into the sternum's lower end they fuse into one body
    (template 7602): each must keep its own sternal end, not hand it to the one above."""
    from ribpath.scene import labelmap_names

    scene = run_source(registry, "phantom.template", {"seed": 7602})
    out = _run(registry, scene)
    ours = sitk.GetArrayFromImage(out["ct_labels"])
    truth_img = attach_label_names(
        scene.get("gt_labels").data, scene.get("gt_labels").meta["labels"]
    )
    truth = sitk.GetArrayFromImage(
        sitk.Resample(truth_img, out["ct_labels"], sitk.Transform(), sitk.sitkNearestNeighbor, 0)
    )
    true_value = {n: v for v, n in labelmap_names(truth_img).items()}
    our_value = {n: int(v) for v, n in out["meta"]["ct_labels"]["labels"].items()}
    cartilage = np.isin(truth, [v for n, v in true_value.items() if n.startswith("cartilage_")])
    for name in ("L5", "R5", "L6", "R6"):
        mine = (ours == our_value[f"cartilage_{name}"]) & cartilage
        own = truth[mine] == true_value[f"cartilage_{name}"]
        assert own.mean() > 0.9, (name, own.mean())
        recall = mine.sum() / (truth == true_value[f"cartilage_{name}"]).sum()
        assert recall > 0.85, (name, recall)
    assert out["metrics"]["dice_cartilage"] >= 0.90
    assert out["metrics"]["chamfer_mm"] <= 0.5


def test_cartilages_are_still_found_at_3mm(registry):
    coarse = run_source(registry, "phantom.template", {"seed": 32, "spacing_mm": 3.0})
    m = _run(registry, coarse)["metrics"]
    assert m["cartilages_found"] == 8
    assert m["branch_labels_correct"] == 1.0


def _image(array: np.ndarray) -> sitk.Image:
    return sitk.GetImageFromArray(array)


@pytest.mark.parametrize(
    ("array", "words"),
    [
        (np.zeros((40, 40), np.int16), "3-D"),
        (np.full((20, 20, 20), 300, np.int16), "Hounsfield"),
        (np.full((20, 20, 20), -1000, np.int16), "no bone"),
    ],
)
def test_bad_ct_is_refused_with_one_clear_line(registry, template, array, words):
    with pytest.raises(MethodError, match=words) as err:
        _run(registry, template, ct=_image(array))
    assert "ct.threshold" in str(err.value) and "\n" not in str(err.value)


def test_a_field_of_view_cut_below_rib_7_and_above_rib_1_keeps_the_numbers(registry, template):
    ct = template.get("ct").data
    origin, spacing = np.array(ct.GetOrigin()), np.array(ct.GetSpacing())
    sternum = template.get("gt_cartilage_surface").data
    names = {v: k for k, v in label_names(sternum).items()}
    st = sternum.points[sternum.point_data["label"] == names["sternum"]]
    z_low, z_high = st[:, 2].min() - 15.0, 0.0  # just below the xiphoid; rib 1's head level
    k0, k1 = (int((z - origin[2]) / spacing[2]) for z in (z_low, z_high))
    cut = ct[:, :, k0:k1]
    out = _run(registry, template, ct=cut)
    assert out["metrics"]["cartilages_found"] == 8
    assert out["metrics"]["branch_labels_correct"] == 1.0


def test_a_field_of_view_below_the_sternum_counts_the_ribs_in_view(registry, template):
    """The costal margin alone (cut below the xiphoid, as a liver CT is): no sternum, ribs
    counted from the lowest in view (the phantom's ribs end at 10), each cartilage named after
    the lowest rib it touches."""
    ct = template.get("ct").data
    truth = template.get("gt_cartilage_surface").data
    names = {v: k for k, v in label_names(truth).items()}
    st = truth.points[truth.point_data["label"] == names["sternum"]]
    k = int((st[:, 2].min() - 5.0 - ct.GetOrigin()[2]) / ct.GetSpacing()[2])
    cut = ct[:, :, :k]
    out = _run(registry, template, ct=cut, lowest_rib=10)
    diag = out["diagnostics"]
    assert diag["sternum"] == "not in view"
    gt = sitk.GetArrayFromImage(template.get("gt_labels").data)[:k]
    gt_names = {int(v): n for v, n in template.get("gt_labels").meta["labels"].items()}
    ribs = {
        side: sum(
            ((gt == v).sum() >= 300) for v, n in gt_names.items() if n.startswith(f"rib_{side}")
        )
        for side in "LR"
    }
    assert diag["ribs_in_view"] == f"L:{ribs['L']},R:{ribs['R']}"
    found = diag["found"].split(",")
    assert {"L10", "R10"} <= set(found)


@pytest.mark.parametrize("radius", [1, 2, 5, 9])
def test_the_distance_map_dilation_is_the_ball_dilation(radius):
    """The zones around bone come from a distance map, not a structuring element: the same
    voxels as scipy's binary_dilation with the ball, on anisotropic blobs that touch the
    volume's faces, and nothing from an empty mask."""
    from scipy import ndimage

    from ribpath_ct.extract import _ball, _dilate

    rng = np.random.default_rng(radius)
    mask = ndimage.gaussian_filter(rng.random((40, 23, 31)), (2.0, 0.7, 1.2)) > 0.53
    mask[0, :3, :] = True  # on the border: nothing outside the volume counts
    assert mask.any() and not mask.all()
    np.testing.assert_array_equal(
        _dilate(mask, radius), ndimage.binary_dilation(mask, _ball(radius))
    )
    assert not _dilate(np.zeros((5, 6, 7), bool), radius).any()


def _sternum_of(widths_mm: list[float], knots_mm: list[float]) -> np.ndarray:
    """A sternum mask (z, y, x at 1 mm, z upwards) whose width down from its top follows the
    piecewise-linear profile ``widths_mm`` at depths ``knots_mm``."""
    depth = np.arange(int(knots_mm[-1]) + 1)
    width = np.interp(depth, knots_mm, widths_mm)
    mask = np.zeros((len(depth) + 10, 12, 80), bool)
    for d, w in zip(depth, width, strict=True):
        half = max(1, int(w / 2 + 0.5))
        mask[len(depth) + 4 - d, 3:9, 40 - half : 40 + half] = True
    return mask


def test_the_sternal_angle_is_the_waist_even_where_the_body_is_as_wide_as_the_manubrium():
    """The angle numbers every cartilage (the 2nd meets the sternum there): a body nearly as
    wide as the manubrium must not pull it up the manubrium's taper, a level too high."""
    from ribpath_ct.extract import sternal_angle

    knots = [0, 15, 55, 80, 120, 150, 170]  # the waist 55 mm below the top
    wide_body = _sternum_of([20, 56, 28, 47, 47, 30, 8], knots)
    top = int(np.flatnonzero(wide_body.any(axis=(1, 2))).max())
    assert abs((top - sternal_angle(wide_body, 1.0)) - 55) <= 3
    # no waist: the manubrium narrows straight into the body, and the quarter-way fall is
    # kept: from 56 mm wide (15 mm down) a quarter of the way to the body's 32 (the median of
    # the middle 40-75 %) is 38 mm wide, which the profile reaches 63 mm down
    tapering = _sternum_of([50, 56, 40, 34, 30, 20, 8], knots)
    assert abs((top - sternal_angle(tapering, 1.0)) - 63) <= 3
