"""What we write, read back the way 3D Slicer and ITK read it; `register` with labelled .vtp
clouds and a starting pose from an ITK transform file."""

from __future__ import annotations

import json

import numpy as np
import pyvista as pv
import SimpleITK as sitk
import vtk

from ribpath.cli import main
from ribpath.inputs import read_points
from ribpath.scene import LinearTransform, Node, Scene, Waypoint, labelled_points
from ribpath.scene import Path as WPath
from tests.conftest import rotation


def test_a_vtp_names_its_space_as_slicer_reads_it_and_a_ras_file_is_turned_to_lps(tmp_path):
    pts = np.array([[10.0, -20.0, 30.0], [1.0, 2.0, 3.0], [-4.0, 5.0, 6.0]])
    cloud = labelled_points(pts, np.array([1, 1, 2]), {1: "L2", 2: "R2"})
    root = Scene([Node("cloud", "points", cloud, "template")]).save(tmp_path / "s")
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(root / "cloud.vtp"))
    reader.Update()
    space = reader.GetOutput().GetFieldData().GetAbstractArray("SPACE")
    assert space is not None and space.GetValue(0) == "LPS"
    back = Scene.load(root).get("cloud").data
    assert np.allclose(back.points, pts) and "SPACE" not in back.field_data
    # a model Slicer saved in RAS reads in LPS
    ras = pv.PolyData(pts * [-1, -1, 1])
    ras.field_data["SPACE"] = np.array(["RAS"])
    ras.save(tmp_path / "ras.vtp")
    assert np.allclose(read_points(tmp_path / "ras.vtp").points, pts)


def test_markups_hold_one_curve_per_side_with_the_probe_direction_in_each_orientation(tmp_path):
    waypoints = [
        Waypoint(
            f"{s}23-{k}",
            np.array([x, -80.0, 10.0 * k]),
            s,
            "2-3",
            d,
            True,
            {"aperture": [0.0, 0.0, 1.0]},
        )
        for s, x, d in (
            ("L", 40.0, np.array([0.0, 1.0, 0.0])),
            ("R", -40.0, np.array([0.0, 0.8, 0.6])),
        )
        for k in (1, 2)
    ]
    root = Scene([Node("path", "path", WPath(waypoints), "template")]).save(tmp_path / "s")
    doc = json.loads((root / "path.mrk.json").read_text())
    assert [m["name"] for m in doc["markups"]] == ["path L", "path R"]
    for markup in doc["markups"]:
        for cp in markup["controlPoints"]:
            w = next(w for w in waypoints if w.id == cp["label"])
            frame = np.array(cp["orientation"]).reshape(3, 3)  # row-major, columns = axes
            assert np.allclose(frame.T @ frame, np.eye(3), atol=1e-9)
            assert np.allclose(frame[:, 2], w.direction / np.linalg.norm(w.direction))
    back = Scene.load(root).get("path").data
    assert [w.id for w in back.waypoints] == [w.id for w in waypoints]


def test_register_takes_labelled_vtp_clouds_and_a_starting_pose_from_an_itk_file(tmp_path):
    rng = np.random.default_rng(4)
    fixed = rng.normal(size=(400, 3)) * [30, 10, 50]
    labels = (fixed[:, 0] > 0).astype(int) + 1
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = (
        rotation(0, 0, 170),
        [300.0, -50.0, 20.0],
    )  # far off: ICP alone fails
    moving = LinearTransform(pose).inverse().apply(fixed)
    pv_fixed = labelled_points(fixed, labels, {1: "R", 2: "L"})
    pv_moving = labelled_points(moving, labels, {1: "R", 2: "L"})
    pv_fixed.save(tmp_path / "fixed.vtp")
    pv_moving.save(tmp_path / "moving.vtp")
    assert "label" in read_points(tmp_path / "moving.vtp").point_data
    # the starting pose as Slicer or ITK would save it: the resampling direction
    sitk.WriteTransform(LinearTransform(pose).inverse().to_sitk(), str(tmp_path / "start.tfm"))
    out = tmp_path / "reg"
    code = main(
        [
            "register",
            str(tmp_path / "moving.vtp"),
            str(tmp_path / "fixed.vtp"),
            "--method",
            "registration.icp",
            "--initial",
            str(tmp_path / "start.tfm"),
            "-o",
            str(out),
        ]
    )
    assert code == 0
    moved = Scene.load(out).get("registered_points").data.points
    assert np.abs(moved - fixed).max() < 1e-3
    # and the transform we write moves a patient point back onto the template under ITK's rule
    itk = sitk.ReadTransform(str(out / "transform.tfm"))
    assert np.allclose(itk.TransformPoint(fixed[0].tolist()), moving[0], atol=1e-3)


def test_a_label_map_has_a_slicer_colour_table_naming_every_value(tmp_path):
    arr = np.zeros((4, 5, 6), np.uint8)
    arr[1, 1:3, 2:4], arr[2, 3, 1] = 10, 17
    img = sitk.GetImageFromArray(arr)
    names = {"10": "cartilage_L2", "17": "cartilage_R5"}
    root = Scene([Node("ct_labels", "labelmap", img, "template", {"labels": names})]).save(
        tmp_path / "s"
    )
    rows = [r.split() for r in (root / "ct_labels.ctbl").read_text().splitlines() if r[:1] != "#"]
    table = {int(r[0]): r[1] for r in rows}
    assert table == {0: "background", 10: "cartilage_L2", 17: "cartilage_R5"}
    assert all(len(r) == 6 and all(0 <= int(v) <= 255 for v in r[2:]) for r in rows)
