"""CT and label-map input: DICOM series choice, refusals with one clear line, the label-map
formats users bring (TotalSegmentator mask folders, Slicer .seg.nrrd), and ct.labelmap on the
phantom, whose labels are the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

from ribpath.cli import main
from ribpath.errors import SceneError
from ribpath.inputs import load_template, read_ct, read_labelmap
from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import attach_label_names, label_names


def _volume(value_range=(-1000, 1200), shape=(6, 16, 16), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(*value_range, size=shape).astype(np.int16)


def write_dicom_series(folder: Path, arr: np.ndarray, uid: str, modality: str = "CT") -> None:
    """Write ``arr`` (z, y, x) as one DICOM series (the real CT's test covers stored values
    with a rescale intercept)."""
    folder.mkdir(parents=True, exist_ok=True)
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    for k, plane in enumerate(arr):
        img = sitk.GetImageFromArray(plane[None])
        img.SetSpacing((0.8, 0.8, 2.0))
        tags = {
            "0008|0060": modality,
            "0020|000e": uid,
            "0020|000d": "1.2.826.0.1.3680043.2.1125.1",
            "0008|0018": f"{uid}.{k + 1}",
            "0020|0013": str(k + 1),
            "0020|0032": f"0\\0\\{2.0 * k}",
            "0020|0037": "1\\0\\0\\0\\1\\0",
        }
        for key, value in tags.items():
            img.SetMetaData(key, value)
        writer.SetFileName(str(folder / f"{uid}.{k}.dcm"))
        writer.Execute(img)


def test_the_ct_series_with_the_most_slices_is_read_in_hu_and_series_picks_another(tmp_path):
    write_dicom_series(tmp_path, _volume(shape=(4, 16, 16)), "1.2.3.4")
    write_dicom_series(tmp_path, _volume(shape=(7, 16, 16), seed=1), "1.2.3.5")
    write_dicom_series(tmp_path, _volume(shape=(9, 16, 16), seed=2), "1.2.3.6", modality="MR")
    ct = read_ct(tmp_path)
    assert ct.GetSize()[2] == 7  # the MR series has more slices but is no CT
    assert np.array_equal(sitk.GetArrayFromImage(ct), _volume(shape=(7, 16, 16), seed=1))
    assert read_ct(tmp_path, "1.2.3.4").GetSize()[2] == 4


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda d: None, "no DICOM series"),
        (lambda d: write_dicom_series(d, _volume(), "1.2.9", "MR"), "no CT series"),
        (lambda d: write_dicom_series(d, _volume((0, 255)), "1.2.8"), "not Hounsfield"),
    ],
)
def test_bad_dicom_folders_are_refused_naming_the_folder(tmp_path, make, words):
    folder = tmp_path / "dicom"
    folder.mkdir()
    make(folder)
    with pytest.raises(SceneError, match=words) as err:
        load_template(folder)
    assert str(folder) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("arr", "words"),
    [
        (np.full((32, 32), -1000, np.int16), "3-D"),
        (np.full((2, 4, 8, 8), -1000, np.int16), "3-D"),
        (np.full((8, 8, 8), 100, np.int16), "not Hounsfield"),
    ],
)
def test_a_ct_file_that_is_not_a_3d_hu_volume_exits_with_one_line(tmp_path, capsys, arr, words):
    path = tmp_path / "ct.nii.gz"
    sitk.WriteImage(sitk.GetImageFromArray(arr), str(path))
    code = main(
        ["run", "--template", str(path), "-o", str(tmp_path / "out"), "--until", "ct_extraction"]
    )
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert words in err and str(path) in err and "\n" not in err
    assert not (tmp_path / "out").exists()


def _labels() -> tuple[np.ndarray, sitk.Image]:
    arr = np.zeros((6, 10, 12), np.uint8)
    arr[1:3, 2:5, 2:6] = 1
    arr[3:5, 5:8, 6:10] = 2
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((0.7, 0.7, 1.5))
    img.SetOrigin((10.0, -5.0, 3.0))
    return arr, img


def test_a_totalsegmentator_mask_folder_reads_as_one_named_label_map(tmp_path):
    arr, img = _labels()
    for value, name in ((1, "costal_cartilages"), (2, "rib_left_7")):
        mask = sitk.GetImageFromArray((arr == value).astype(np.uint8))
        mask.CopyInformation(img)
        sitk.WriteImage(mask, str(tmp_path / f"{name}.nii.gz"))
    out, names = read_labelmap(tmp_path)
    got = sitk.GetArrayFromImage(out)
    inverse = {n: v for v, n in names.items()}
    assert set(names.values()) == {"costal_cartilages", "rib_left_7"}
    assert np.array_equal(got == inverse["costal_cartilages"], arr == 1)
    assert np.array_equal(got == inverse["rib_left_7"], arr == 2)
    assert out.GetOrigin() == img.GetOrigin()


def test_a_slicer_segmentation_reads_with_its_segment_names(tmp_path):
    arr, img = _labels()
    seg = sitk.Cast(img, sitk.sitkUInt8)
    for i, (value, name) in enumerate(((1, "Costal cartilage"), (2, "rib_right_8"))):
        seg.SetMetaData(f"Segment{i}_Name", name)
        seg.SetMetaData(f"Segment{i}_LabelValue", str(value))
        seg.SetMetaData(f"Segment{i}_Layer", "0")
    path = tmp_path / "ct.seg.nrrd"
    sitk.WriteImage(seg, str(path))
    out, names = read_labelmap(path)
    inverse = {n: v for v, n in names.items()}
    got = sitk.GetArrayFromImage(out)
    assert np.array_equal(got == inverse["Costal cartilage"], arr == 1)
    assert np.array_equal(got == inverse["rib_right_8"], arr == 2)


def test_labelmap_route_needs_a_label_map(tmp_path):
    from ribpath.errors import MethodError

    registry = Registry(only={"ribpath_ct"})
    method = registry.method("ct.labelmap")
    ct = sitk.GetImageFromArray(np.full((8, 8, 8), -1000, np.int16))
    with pytest.raises(MethodError, match="--template-labels"):
        registry.run_method(method, {"ct": ct}, registry.make_params(method, {}, "t"), "t")


def test_labelmap_route_on_the_phantom_splits_the_cartilage_by_rib_exactly():
    """All cartilages merged into one label, as TotalSegmentator gives them: the split by rib
    must give back the phantom's own cartilages, every name right."""
    registry = Registry(only={"ribpath_phantom", "ribpath_ct"})
    scene = run_source(registry, "phantom.template", {"seed": 33})
    gt = scene.get("gt_labels")
    names = {int(k): v for k, v in gt.meta["labels"].items()}
    merged_value = max(names) + 1
    arr = sitk.GetArrayFromImage(gt.data)
    cart = [v for v, n in names.items() if n.startswith("cartilage_")]
    arr = np.where(np.isin(arr, cart), merged_value, arr).astype(np.uint16)
    seg = sitk.GetImageFromArray(arr)
    seg.CopyInformation(gt.data)
    merged = {v: n for v, n in names.items() if v not in cart} | {merged_value: "costal_cartilages"}
    method = registry.method("ct.labelmap")
    inputs = {
        "ct": scene.get("ct").data,
        "segmentation": attach_label_names(seg, merged),
        "gt_labels": attach_label_names(gt.data, names),
        "gt_cartilage_surface": scene.get("gt_cartilage_surface").data,
    }
    out, _ = registry.run_method(method, inputs, registry.make_params(method, {}, "t"), "t")
    m = out["metrics"]
    assert m["cartilages_found"] == 8
    assert m["branch_labels_correct"] == 1.0
    assert m["dice_cartilage"] >= 0.9
    assert {"L2", "L5", "R3", "sternum"} <= set(label_names(out["cartilage_points"]).values())
