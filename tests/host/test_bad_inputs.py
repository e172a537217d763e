"""Bad inputs: each gives one clear error naming the file or parameter and leaves scenes intact."""

from __future__ import annotations

import gzip
import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import pyvista as pv

from ribpath.errors import DataError, SceneError
from ribpath.scene import LinearTransform, Node, Scene, Sweep, Waypoint
from ribpath.scene import Path as WPath
from tests.conftest import make_scene, make_sweep


def _manifest(root: Path) -> dict:
    return json.loads((root / "scene.json").read_text())


def _write_manifest(root: Path, doc: dict) -> None:
    (root / "scene.json").write_text(json.dumps(doc))


def _node(doc: dict, node_id: str) -> dict:
    return next(n for n in doc["nodes"] if n["id"] == node_id)


def _replace_file(root: Path, node_id: str, data: bytes) -> None:
    """Overwrite a node's file and fix its hash, so only the contents are wrong."""
    doc = _manifest(root)
    n = _node(doc, node_id)
    (root / n["file"]).write_bytes(data)
    n["sha256"] = hashlib.sha256(data).hexdigest()
    _write_manifest(root, doc)


def truncated_nifti(root):
    _replace_file(root, "ct", (root / "ct.nii.gz").read_bytes()[:200])
    return "ct.nii.gz"


def gzip_ok_but_nifti_short(root):
    raw = gzip.decompress((root / "ct.nii.gz").read_bytes())
    _replace_file(root, "ct", gzip.compress(raw[:400]))
    return "ct.nii.gz"


def dotdot_path(root):
    doc = _manifest(root)
    _node(doc, "ct")["file"] = "../outside.nii.gz"
    _write_manifest(root, doc)
    return "leaves the scene folder"


def absolute_path(root):
    doc = _manifest(root)
    _node(doc, "ct")["file"] = "/etc/passwd"
    _write_manifest(root, doc)
    return "leaves the scene folder"


def symlink_escape(root):
    (root.parent / "elsewhere.nii.gz").write_bytes((root / "ct.nii.gz").read_bytes())
    (root / "ct.nii.gz").unlink()
    (root / "ct.nii.gz").symlink_to(root.parent / "elsewhere.nii.gz")
    return "leaves the scene folder"


def wrong_version(root):
    doc = _manifest(root)
    doc["version"] = 99
    _write_manifest(root, doc)
    return "unknown scene format version 99"


def not_a_ribpath_manifest(root):
    doc = _manifest(root)
    doc["format"] = "something-else"
    _write_manifest(root, doc)
    return "not a ribpath scene"


def malformed_json(root):
    (root / "scene.json").write_text('{"format": "ribpath-scene", "nodes": [')
    return "malformed JSON"


def missing_file(root):
    (root / "bone_mesh.vtp").unlink()
    return "bone_mesh.vtp: file listed in scene.json is missing"


def hash_mismatch(root):
    with open(root / "cartilage_points.vtp", "ab") as fh:
        fh.write(b"x")
    return "cartilage_points.vtp: sha256 does not match"


def wrong_kind(root):
    doc = _manifest(root)
    _node(doc, "bone_mesh")["kind"] = "image"
    _write_manifest(root, doc)
    return "bone_mesh.vtp: cannot read as image"


def unknown_kind(root):
    doc = _manifest(root)
    _node(doc, "ct")["kind"] = "hologram"
    _write_manifest(root, doc)
    return "unknown kind 'hologram'"


def duplicate_ids(root):
    doc = _manifest(root)
    doc["nodes"].append(dict(_node(doc, "ct")))
    _write_manifest(root, doc)
    return "node id 'ct' appears twice"


def missing_manifest_field(root):
    doc = _manifest(root)
    del _node(doc, "ct")["sha256"]
    _write_manifest(root, doc)
    return "invalid manifest at nodes.0.sha256"


def corrupt_sequence(root):
    text = (root / "sweep.seq.mha").read_bytes()
    _replace_file(root, "sweep", text.replace(b"DimSize = 32 24 5", b"DimSize = 32 24 9"))
    return "sweep.seq.mha"


def markups_not_json_object(root):
    _replace_file(root, "template_waypoints", b'{"markups": "nope"}')
    return "template_waypoints.mrk.json: cannot read as path"


def png_not_png(root):
    _replace_file(root, "plot", b"GIF89a....")
    return "plot.png: cannot read as figure: not a PNG file"


def not_a_folder(root):
    shutil.rmtree(root)
    return "not a scene folder"


LOAD_CASES: list[Callable[[Path], str]] = [
    truncated_nifti,
    gzip_ok_but_nifti_short,
    dotdot_path,
    absolute_path,
    symlink_escape,
    wrong_version,
    not_a_ribpath_manifest,
    malformed_json,
    missing_file,
    hash_mismatch,
    wrong_kind,
    unknown_kind,
    duplicate_ids,
    missing_manifest_field,
    corrupt_sequence,
    markups_not_json_object,
    png_not_png,
    not_a_folder,
]


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    root = tmp_path_factory.mktemp("good") / "scene"
    make_scene().save(root)
    return root


@pytest.mark.parametrize("corrupt", LOAD_CASES, ids=lambda f: f.__name__)
def test_loading_a_bad_scene_is_refused_with_the_file_named(corrupt, saved, tmp_path):
    root = tmp_path / "scene"
    shutil.copytree(saved, root)
    expected = corrupt(root)
    with pytest.raises(SceneError) as err:
        Scene.load(root)
    message = str(err.value)
    assert expected in message
    assert "\n" not in message


def _sweep(**changes) -> Sweep:
    s = make_sweep()
    for k, v in changes.items():
        setattr(s, k, v)
    return s


def _bad_rotation() -> Sweep:
    s = make_sweep()
    s.image_to_reference = s.image_to_reference.copy()
    s.image_to_reference[2, :3, :3] *= 1.3
    return s


BAD_NODES = {
    "nan points": (Node("p", "points", pv.PolyData(np.array([[0, 0, np.nan]] * 3))), "NaN"),
    "empty points": (Node("p", "points", pv.PolyData()), "empty"),
    "mesh without faces": (Node("m", "mesh", pv.PolyData(np.eye(3))), "no faces"),
    "empty sweep": (
        Node(
            "s",
            "sweep",
            _sweep(
                frames=np.zeros((0, 4, 4), np.uint8),
                image_to_reference=np.zeros((0, 4, 4)),
                timestamps=np.zeros(0),
            ),
        ),
        "no frames",
    ),
    "frame/pose mismatch": (
        Node("s", "sweep", _sweep(image_to_reference=np.tile(np.eye(4), (3, 1, 1)))),
        "5 frames but image_to_reference",
    ),
    "frame/timestamp mismatch": (
        Node("s", "sweep", _sweep(timestamps=np.zeros(2))),
        "2 timestamps",
    ),
    "non-orthonormal pose": (Node("s", "sweep", _bad_rotation()), "frame 2"),
    "float sweep frames": (Node("s", "sweep", _sweep(frames=np.zeros((5, 4, 4)))), "uint8"),
    "time going backwards": (
        Node("s", "sweep", _sweep(timestamps=np.array([0, 1, 2, 1.5, 3.0]))),
        "increasing",
    ),
    "non-rigid 'rigid' transform": (
        Node("t", "transform", LinearTransform(np.diag([2.0, 1, 1, 1])), meta={"rigid": True}),
        "not orthonormal",
    ),
    "duplicate waypoints": (
        Node("w", "path", WPath([Waypoint("a", np.zeros(3)), Waypoint("a", np.ones(3))])),
        "duplicate waypoint ids",
    ),
    "nan waypoint": (
        Node("w", "path", WPath([Waypoint("a", np.array([0, np.nan, 0]))])),
        "waypoint 'a'",
    ),
    "table with NaN": (Node("t", "table", {"x": float("nan")}), "finite"),
    "labelmap without names": (
        Node("l", "labelmap", make_scene().get("ct_labels").data),
        "meta['labels']",
    ),
    "unknown kind": (Node("x", "hologram", 1), "unknown kind"),
    "bad node id": (Node("../x", "table", {}), "node id"),
}


@pytest.mark.parametrize("name", list(BAD_NODES))
def test_bad_node_data_is_refused_and_saved_scene_kept(name, tmp_path):
    node, expected = BAD_NODES[name]
    root = make_scene().save(tmp_path / "s")
    before = {p.name: p.read_bytes() for p in root.iterdir()}
    scene = Scene.load(root)
    with pytest.raises(DataError, match=expected.replace("[", r"\[").replace("]", r"\]")):
        scene.add(node)
    scene.save(root)
    assert {p.name: p.read_bytes() for p in root.iterdir()} == before


def test_data_broken_after_add_is_refused_at_save_without_touching_the_old_scene(tmp_path):
    root = make_scene().save(tmp_path / "s")
    before = {p.name: p.read_bytes() for p in root.iterdir()}
    scene = Scene.load(root)
    scene.get("cartilage_points").data.points[0] = np.nan
    with pytest.raises(DataError, match="cartilage_points"):
        scene.save(root)
    assert {p.name: p.read_bytes() for p in root.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_unknown_provenance_fields_are_refused_naming_the_manifest(saved, tmp_path):
    root = tmp_path / "scene"
    shutil.copytree(saved, root)
    doc = _manifest(root)
    _node(doc, "ct")["provenance"]["colour"] = "blue"
    _write_manifest(root, doc)
    with pytest.raises(SceneError, match="scene.json: invalid manifest at nodes.0.provenance"):
        Scene.load(root)
