"""Both CT-extraction routes on a real contrast-enhanced CT (DICOM, no sternum in view), scored
against TotalSegmentator's label map of it; the planner on that partial template."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage

from ribpath.cli import main
from ribpath.inputs import read_ct, read_labelmap
from ribpath.registry import Registry
from ribpath.scene import attach_label_names, label_names
from ribpath_ct.reference import score_cloud

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "ct"
DICOM, SEG = REAL / "example_ct_dicom", REAL / "example_seg_dicom.nii.gz"
pytestmark = pytest.mark.skipif(not DICOM.is_dir(), reason="shared real CT not present")
CARTILAGE, LIVER = 117, 5  # TotalSegmentator v2 `total` ids


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry(only={"ribpath_ct"})


@pytest.fixture(scope="module")
def ct() -> sitk.Image:
    return read_ct(DICOM)


@pytest.fixture(scope="module")
def seg() -> sitk.Image:
    img, names = read_labelmap(SEG)
    return attach_label_names(img, names)


def _run(registry, method_id, inputs):
    method = registry.method(method_id)
    params = registry.make_params(method, {}, "t")
    return registry.run_method(method, inputs, params, "t")[0]


@pytest.fixture(scope="module")
def threshold(registry, ct):
    return _run(registry, "ct.threshold", {"ct": ct})


@pytest.fixture(scope="module")
def labelmap(registry, ct, seg):
    return _run(registry, "ct.labelmap", {"ct": ct, "segmentation": seg})


def test_the_dicom_series_reads_in_hounsfield_units(ct):
    arr = sitk.GetArrayViewFromImage(ct)
    assert ct.GetSize() == (512, 512, 20)
    assert arr.min() <= -1000 and arr.max() > 1000  # air and cortical bone


def test_totalsegmentator_names_come_from_the_nifti_header():
    _, names = read_labelmap(SEG)
    assert names[CARTILAGE] == "costal_cartilages"
    assert names[LIVER] == "liver"
    assert names[97] == "rib_left_6" and names[115] == "rib_right_12"


def test_threshold_finds_the_cartilage_and_never_the_liver(threshold):
    score = score_cloud(
        threshold["cartilage_points"], sitk.ReadImage(str(SEG)), [CARTILAGE], [LIVER]
    )
    assert score["on_cartilage"] >= 0.90
    assert score["front_covered"] >= 0.80
    assert score["in_organs"] == 0


def test_threshold_without_a_sternum_names_branches_by_side_and_rib(threshold):
    names = set(label_names(threshold["cartilage_points"]).values())
    assert names and "sternum" not in names
    assert all(n[0] in "LR" and 1 <= int(n[1:]) <= 12 for n in names)
    assert {n[0] for n in names} == {"L", "R"}
    diag = threshold["diagnostics"]
    assert diag["sternum"] == "not in view"
    assert "lowest in view" in diag["numbering"]


def test_labelmap_route_covers_the_cartilage_and_names_branches_by_their_rib(labelmap, seg):
    cloud = labelmap["cartilage_points"]
    score = score_cloud(cloud, sitk.ReadImage(str(SEG)), [CARTILAGE], [LIVER])
    assert score["on_cartilage"] >= 0.99
    assert score["front_covered"] >= 0.95
    assert score["in_organs"] == 0
    # each branch is named after the labelled rib nearest to its points
    grid = sitk.DICOMOrient(seg, "LPS")
    lab = sitk.GetArrayFromImage(grid)
    names = read_labelmap(SEG)[1]
    ribs = {v: n for v, n in names.items() if n.startswith("rib_")}
    _, nearest = ndimage.distance_transform_edt(~np.isin(lab, list(ribs)), return_indices=True)
    for value, name in label_names(cloud).items():
        pts = cloud.points[cloud.point_data["label"] == value]
        ijk = np.rint((pts - grid.GetOrigin()) / grid.GetSpacing()).astype(int)[:, ::-1]
        ijk = np.clip(ijk, 0, np.array(lab.shape) - 1)
        rib_values = lab[tuple(nearest[:, ijk[:, 0], ijk[:, 1], ijk[:, 2]])]
        side, number = ribs[int(np.bincount(rib_values).argmax())].split("_")[1:]
        assert name == f"{side[0].upper()}{number}"


def test_run_takes_the_dicom_folder_and_the_label_map_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(
        [
            "run",
            "--template",
            str(DICOM),
            "--template-labels",
            str(SEG),
            "--ct",
            "ct.labelmap",
            "--until",
            "ct_extraction",
            "-o",
            str(out),
            "--json",
            str(tmp_path / "s.json"),
        ]
    )
    assert code == 0, capsys.readouterr().err
    stage = json.loads((tmp_path / "s.json").read_text())["stages"]["ct_extraction"]
    assert stage["method"] == "ct.labelmap"
    assert stage["diagnostics"]["numbering"] == "rib labels of the label map"
    manifest = json.loads((out / "scene" / "scene.json").read_text())
    assert {"ct", "ct_segmentation", "cartilage_points", "ct_labels"} <= {
        n["id"] for n in manifest["nodes"]
    }
    assert (out / "report.html").stat().st_size > 10_000
