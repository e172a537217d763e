"""Inputs that used to be accepted silently are refused with one line naming what is wrong."""

from __future__ import annotations

import gzip
import json
import struct
import zlib

import numpy as np
import pytest
import SimpleITK as sitk

from ribpath.cli import main
from ribpath.errors import DataError, MethodError, ParamsError, SceneError
from ribpath.inputs import load_template, read_points
from ribpath.registry import Registry
from ribpath.scene import Node, Scene, Sweep
from ribpath.scene.storage import read_sequence_metafile
from tests.conftest import make_scene, make_sweep


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry(only={"ribpath_reg_icp", "ribpath_reg_nicp", "ribpath_ct"})


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    return err


def test_a_boolean_is_refused_where_a_number_or_none_is_asked_for(registry):
    method = registry.method("ct.threshold")  # bone_low_hu: a number, or unset (automatic)
    with pytest.raises(ParamsError, match="bone_low_hu: expected a number"):
        registry.make_params(method, {"bone_low_hu": True}, "t")
    assert registry.make_params(method, {"bone_low_hu": None}, "t").bone_low_hu is None


def test_two_column_point_files_are_refused(tmp_path, capsys):
    np.savetxt(tmp_path / "a.txt", np.ones((5, 2)))
    with pytest.raises(SceneError, match="N x 3.*add a z column"):
        read_points(tmp_path / "a.txt")


@pytest.mark.parametrize("value", ["inf", "nan", "true"])
def test_set_refuses_infinity_nan_and_booleans_for_numbers(tmp_path, capsys, value):
    np.savetxt(tmp_path / "a.txt", np.random.default_rng(0).normal(size=(50, 3)))
    code = main(
        [
            "register",
            str(tmp_path / "a.txt"),
            str(tmp_path / "a.txt"),
            "--method",
            "registration.icp",
            "-o",
            str(tmp_path / "o"),
            "--set",
            f"max_correspondence_mm={value}",
        ]
    )
    assert code != 0
    assert "max_correspondence_mm" in _one_line(capsys)
    assert not (tmp_path / "o").exists()


def test_nicp_refuses_an_empty_stiffness_schedule(registry):
    method = registry.method("registration.nicp")
    with pytest.raises(ParamsError, match="stiffness"):
        registry.make_params(method, {"stiffness": []}, "t")


def test_icp_with_no_correspondence_fails_with_its_reason(registry):
    rng = np.random.default_rng(1)
    import pyvista as pv

    a = pv.PolyData(rng.normal(size=(100, 3)))
    b = pv.PolyData(rng.normal(size=(100, 3)) + 1000.0)
    method = registry.method("registration.icp")
    with pytest.raises(MethodError, match="no point of the fixed cloud came within"):
        registry.run_method(
            method, {"moving": a, "fixed": b}, registry.make_params(method, {}, "t"), "t"
        )


def test_nan_in_the_manifest_is_refused_on_load(tmp_path):
    root = make_scene().save(tmp_path / "s")
    doc = json.loads((root / "scene.json").read_text())
    doc["meta"]["x"] = float("nan")
    (root / "scene.json").write_text(json.dumps(doc))  # json writes NaN, which is no JSON
    with pytest.raises(SceneError, match="NaN"):
        Scene.load(root)


@pytest.mark.parametrize("spacing", [0.0, -1.0, float("nan"), 1e30])
def test_a_nifti_with_bad_spacing_is_refused_not_replaced(tmp_path, spacing):
    path = tmp_path / "ct.nii.gz"
    arr = np.full((6, 6, 6), -1000, np.int16)
    arr[3, 3, 3] = 900
    sitk.WriteImage(sitk.GetImageFromArray(arr), str(path))
    raw = bytearray(gzip.decompress(path.read_bytes()))
    raw[80:84] = struct.pack("<f", spacing)  # pixdim[1]
    path.write_bytes(gzip.compress(bytes(raw)))
    with pytest.raises(SceneError, match="spacing") as err:
        load_template(path)
    assert "ct.nii.gz" in str(err.value)


def test_repeated_or_missing_timestamps_are_refused(tmp_path):
    sweep = make_sweep(4)
    stuck = Sweep(sweep.frames, sweep.image_to_reference, np.zeros(4), sweep.spacing)
    with pytest.raises(DataError, match="strictly increasing"):
        Scene([Node("sweep", "sweep", stuck, "patient")]).save(tmp_path / "s")


def test_a_zlib_bomb_in_a_sequence_file_is_refused_before_it_inflates(tmp_path):
    sweep = make_sweep(1)
    Scene([Node("sweep", "sweep", sweep, "patient")]).save(tmp_path / "s")
    path = tmp_path / "s" / "sweep.seq.mha"
    raw = path.read_bytes()
    cut = raw.index(b"ElementDataFile = LOCAL\n") + len(b"ElementDataFile = LOCAL\n")
    path.write_bytes(raw[:cut] + zlib.compress(b"\0" * (64 << 20)))  # 64 MiB for 768 bytes
    with pytest.raises(SceneError, match="inflates past"):
        read_sequence_metafile(path)


def test_a_far_outlier_does_not_blow_up_the_stored_field() -> None:
    from ribpath.geometry import field_bounds
    from ribpath.scene import DisplacementFieldTransform
    from ribpath.scene.transforms import MAX_FIELD_NODES

    rng = np.random.default_rng(0)
    cloud = rng.uniform(-100, 100, (3000, 3))
    lower, upper = field_bounds(np.vstack([cloud, [[1500.0, 1500.0, 1500.0]]]))
    assert np.all(upper < 200) and np.all(lower > -200)  # the outlier is not in the box
    plain_lower, _ = field_bounds(cloud)
    assert np.all(plain_lower <= cloud.min(0) - 15 + 1e-9)  # a clean cloud: bbox + margin
    field = DisplacementFieldTransform.from_function(
        lambda p: p + 1.0, [0, 0, 0], [1500, 1500, 1500], 4.0
    )
    size = field.field.GetSize()
    assert size[0] * size[1] * size[2] <= MAX_FIELD_NODES
    assert np.allclose(field.apply(np.array([[700.0, 700.0, 700.0]])), 701.0)


def test_vtk_s_own_log_is_folded_into_one_error_line(tmp_path, capfd):
    bad = tmp_path / "cloud.vtp"
    bad.write_text('<VTKFile type="PolyData" version="1.0"><PolyData><Piece NumberOfPoints="5">')
    good = tmp_path / "fixed.txt"
    np.savetxt(good, np.random.default_rng(0).random((20, 3)) * 50)
    out_dir = str(tmp_path / "out")
    code = main(["register", str(bad), str(good), "--method", "registration.icp", "-o", out_dir])
    out, err = capfd.readouterr()
    assert code == 1
    lines = [line for line in (out + err).splitlines() if line.strip()]
    assert len(lines) == 1, lines  # VTK's dozen coloured lines stay off the terminal
    assert "cloud.vtp" in lines[0] and "VTK: Error parsing XML" in lines[0]
