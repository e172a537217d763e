"""Scene model: every kind round-trips, opens with independent readers, saves atomically."""

from __future__ import annotations

import json

import nibabel
import numpy as np
import pytest
import SimpleITK as sitk
import vtk

from ribpath.scene import (
    DisplacementFieldTransform,
    LinearTransform,
    Node,
    Scene,
    nearest_rigid,
    same_data,
)
from ribpath.scene.node import KINDS


def test_every_kind_round_trips(scene, tmp_path):
    assert {n.kind for n in scene} == set(KINDS)
    scene.save(tmp_path / "s")
    loaded = Scene.load(tmp_path / "s")
    assert loaded.ids == scene.ids
    for node in scene:
        other = loaded.get(node.id)
        assert (other.kind, other.frame, other.meta) == (node.kind, node.frame, node.meta)
        assert same_data(node.kind, node.data, other.data), node.id


def test_images_are_bit_identical_and_points_exact(scene, tmp_path):
    scene.save(tmp_path / "s")
    loaded = Scene.load(tmp_path / "s")
    a = sitk.GetArrayFromImage(scene.get("ct").data)
    b = sitk.GetArrayFromImage(loaded.get("ct").data)
    assert a.dtype == b.dtype and np.array_equal(a, b)
    pa, pb = scene.get("cartilage_points").data.points, loaded.get("cartilage_points").data.points
    assert np.abs(pa - pb).max() <= 1e-6


def test_files_open_with_independent_readers(scene, tmp_path):
    root = scene.save(tmp_path / "s")
    nii = nibabel.load(root / "ct.nii.gz")
    assert nii.shape == (16, 14, 12)
    assert np.array_equal(
        np.asarray(nii.dataobj).transpose(2, 1, 0), sitk.GetArrayFromImage(scene.get("ct").data)
    )
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(root / "cartilage_points.vtp"))
    reader.Update()
    assert reader.GetOutput().GetNumberOfPoints() == 200
    # ITK and Slicer read a transform file as the resampling direction: patient -> template
    t = sitk.ReadTransform(str(root / "alignment.tfm"))
    template_point = np.array([1.0, 2.0, 3.0])
    patient_point = scene.get("alignment").data.apply(template_point[None])[0]
    assert np.allclose(t.TransformPoint(patient_point.tolist()), template_point)
    seq = sitk.ReadImage(str(root / "sweep.seq.mha"))
    assert seq.GetSize() == (32, 24, 5)
    assert np.array_equal(sitk.GetArrayFromImage(seq), scene.get("sweep").data.frames)
    m = np.array(seq.GetMetaData("Seq_Frame0002_ImageToReferenceTransform").split(), float)
    sweep = scene.get("sweep").data
    # as Slicer reads it: pixel indices -> RAS mm; LPS is RAS with x and y negated
    ras = m.reshape(4, 4) @ np.array([7.0, 5.0, 0.0, 1.0])
    lps = sweep.pixel_to_reference(2, np.array([5.0]), np.array([7.0]))[0]
    assert np.allclose(ras[:3] * [-1, -1, 1], lps)
    field = sitk.ReadImage(str(root / "transform.nii.gz"))
    assert field.GetNumberOfComponentsPerPixel() == 3
    assert nibabel.load(root / "transform.nii.gz").header["intent_code"] == 1006  # Slicer's
    itk = sitk.DisplacementFieldTransform(sitk.Cast(field, sitk.sitkVectorFloat64))
    points = np.array([[0.0, 0.0, 0.0], [20.0, -10.0, 15.0], [-30.0, 25.0, -5.0]])
    moved = scene.get("transform").data.apply(points)
    back = np.array([itk.TransformPoint(p.tolist()) for p in moved])
    assert np.abs(back - points).max() < 0.05  # the template points, under ITK's convention
    markups = json.loads((root / "template_waypoints.mrk.json").read_text())
    assert markups["markups"][0]["coordinateSystem"] == "LPS"
    assert len(markups["markups"][0]["controlPoints"]) == 4


def test_same_scene_same_bytes(tmp_path):
    from tests.conftest import make_scene

    a, b = make_scene(3).save(tmp_path / "a"), make_scene(3).save(tmp_path / "b")
    for f in sorted(p.name for p in a.iterdir()):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f


def test_resave_copies_into_another_folder_and_links_within_its_own(scene, tmp_path):
    scene.save(tmp_path / "s")
    loaded = Scene.load(tmp_path / "s")
    loaded.save(tmp_path / "t")  # an output never shares storage with its input
    first = (tmp_path / "t" / "ct.nii.gz").stat().st_ino
    assert first != (tmp_path / "s" / "ct.nii.gz").stat().st_ino
    loaded.save(tmp_path / "t")  # a later save of the same scene reuses its own files
    assert (tmp_path / "t" / "ct.nii.gz").stat().st_ino == first
    loaded.save(tmp_path / "s")  # back where it came from: files survive the swap
    Scene.load(tmp_path / "s")


def test_linear_transform_inverse_and_itk_round_trip():
    from tests.conftest import rotation

    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation(10, 20, 30), [1, 2, 3]
    t = LinearTransform(m)
    pts = np.random.default_rng(0).normal(size=(10, 3))
    assert np.allclose(t.inverse().apply(t.apply(pts)), pts)
    assert np.allclose(LinearTransform.from_sitk(t.to_sitk()).matrix, m)
    euler = sitk.Euler3DTransform((5.0, 0.0, 0.0), 0.1, 0.2, 0.3, (1.0, 2.0, 3.0))
    lt = LinearTransform.from_sitk(euler)
    assert np.allclose(lt.apply(pts[:1])[0], euler.TransformPoint(pts[0].tolist()))


def test_displacement_field_interpolates_a_smooth_warp():
    fn = lambda p: p + np.array([2.0, 0.0, 0.0]) * (p[:, :1] / 50.0)  # noqa: E731
    t = DisplacementFieldTransform.from_function(fn, [-60] * 3, [60] * 3, 5.0)
    pts = np.random.default_rng(1).uniform(-50, 50, size=(100, 3))
    assert np.abs(t.apply(pts) - fn(pts)).max() < 1e-9  # linear warp: exact


def test_a_field_file_of_a_turned_map_reads_back_in_itk_bounded_everywhere(tmp_path):
    """A registration's map carries the template (body frame) into the robot frame, here a
    turn of 120 degrees. ITK reads the written field as the inverse map: at the moved points
    it gives the template points back, and where the box maps onto nothing it holds a bounded
    value, not the steps of an inverse search that drifted off (billions of mm before)."""
    from tests.conftest import rotation

    turn, shift = rotation(90, 0, 90), np.array([300.0, -200.0, 100.0])

    def fn(p):
        return (p + 2.0 * np.sin(p / 25.0)) @ turn.T + shift

    field = DisplacementFieldTransform.from_function(fn, [-80, -40, -60], [80, 40, 60], 4.0)
    Scene([Node("transform", "transform", field, "none")]).save(tmp_path / "s")
    img = sitk.ReadImage(str(tmp_path / "s" / "transform.nii.gz"))
    disp = np.linalg.norm(sitk.GetArrayFromImage(img), axis=-1)
    reach = np.linalg.norm(shift) + np.linalg.norm([160, 80, 120])  # the box's span and shift
    assert disp.max() < reach, disp.max()
    itk = sitk.DisplacementFieldTransform(sitk.Cast(img, sitk.sitkVectorFloat64))
    points = np.random.default_rng(4).uniform([-60, -25, -45], [60, 25, 45], (200, 3))
    back = np.array([itk.TransformPoint(p.tolist()) for p in field.apply(points)])
    assert np.abs(back - points).max() < 0.3


def test_a_rigid_method_starts_from_the_rigid_motion_nearest_a_field():
    """A field that is a rigid motion gives that motion back; a linear start passes as is."""
    from tests.conftest import rotation

    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation(3, -5, 12), [4.0, -2.0, 7.0]
    rigid = LinearTransform(m)
    field = DisplacementFieldTransform.from_function(rigid.apply, [-60] * 3, [60] * 3, 5.0)
    pts = np.random.default_rng(2).uniform(-50, 50, size=(200, 3))
    assert np.allclose(nearest_rigid(field, pts).matrix, m, atol=1e-6)
    assert nearest_rigid(rigid, pts) is rigid


def test_save_refuses_to_overwrite_a_non_scene_folder(scene, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(Exception, match="not a scene folder"):
        scene.save(tmp_path / "mine")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_step_records_are_read_by_stage_and_method():
    scene = Scene(
        meta={
            "steps": [
                {"step": "ct", "stage": "ct_extraction", "method": "ct.threshold"},
                {"step": "reg", "stage": "registration", "method": "registration.icp"},
                {"step": "reg2", "stage": "registration", "method": "registration.cpd"},
            ]
        }
    )
    assert [s["step"] for s in scene.steps(stage="registration")] == ["reg", "reg2"]
    assert [s["step"] for s in scene.steps(method="registration.cpd")] == ["reg2"]
    scene.steps()[0]["step"] = "changed"  # a copy: the scene's record stays
    assert scene.meta["steps"][0]["step"] == "ct"
