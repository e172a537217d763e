"""Registration from a real CT's cartilage (TotalSegmentator's label map, no sternum in view)
onto a posed, half-sampled, noisy copy of itself that names only its sides, as a compounded
sweep does: the default method runs on it and keeps a good start good."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ribpath.inputs import read_ct, read_labelmap
from ribpath.registry import Registry
from ribpath.scene import LinearTransform, attach_label_names, label_names, labelled_points

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "ct"
DICOM, SEG = REAL / "example_ct_dicom", REAL / "example_seg_dicom.nii.gz"
pytestmark = pytest.mark.skipif(not DICOM.is_dir(), reason="shared real CT not present")


def _run(registry: Registry, method_id: str, inputs: dict) -> dict:
    method = registry.method(method_id)
    return registry.run_method(method, inputs, registry.make_params(method, {}, "t"), "t")[0]


@pytest.fixture(scope="module")
def pose() -> dict:
    registry = Registry(only={"ribpath_ct", "ribpath_reg_dense_graph"})
    img, names = read_labelmap(SEG)
    inputs = {"ct": read_ct(DICOM), "segmentation": attach_label_names(img, names)}
    ct = _run(registry, "ct.labelmap", inputs)["cartilage_points"]
    pts, lab = np.asarray(ct.points, float), np.asarray(ct.point_data["label"])
    names = label_names(ct)
    side = np.array([{"L": 1, "R": 2}.get(names[v][:1], 3) for v in lab])
    rng = np.random.default_rng(0)
    turn = Rotation.from_euler("xyz", [8.0, -5.0, 30.0], degrees=True)
    shift = np.array([20.0, -40.0, 10.0])
    keep = rng.random(len(pts)) < 0.5
    posed = turn.apply(pts[keep]) + shift + rng.normal(0, 0.5, (keep.sum(), 3))
    fixed = labelled_points(posed, side[keep], {1: "left", 2: "right", 3: "sternum"})
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = turn.as_matrix(), shift
    truth = turn.apply(pts) + shift
    # a start 2 mm and 1 degree (about the cloud's centre) off, about what the alignment
    # leaves on a patient
    off, centre = np.eye(4), truth.mean(0)
    off[:3, :3] = Rotation.from_euler("z", 1.0, degrees=True).as_matrix()
    off[:3, 3] = centre - off[:3, :3] @ centre + np.array([2.0, 0.0, 0.0])
    return {
        "registry": registry,
        "moving": ct,
        "fixed": fixed,
        "initial": LinearTransform(off @ m),
        "truth": truth,
    }


def test_the_dense_graph_registers_a_real_ct_without_a_sternum(pose) -> None:
    names = set(label_names(pose["moving"]).values())
    assert "sternum" not in names and len(names) >= 2
    inputs = {k: pose[k] for k in ("moving", "fixed", "initial")}
    out = _run(pose["registry"], "registration.dense-graph", inputs)
    pts = np.asarray(pose["moving"].points)
    before = np.linalg.norm(pose["initial"].apply(pts) - pose["truth"], axis=1).mean()
    after = np.linalg.norm(out["transform"].apply(pts) - pose["truth"], axis=1).mean()
    assert after < 0.7 * before and after < 1.5, (before, after)
    assert out["diagnostics"]["unsupported_branches"] == []
