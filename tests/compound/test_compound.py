"""compounding.pnn: volume reconstruction of known objects, compounding rules, P_us against the
phantom's true cartilage surface, and refusals of bad input."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv
from scipy.spatial import cKDTree

from ribpath import DataError, ParamsError
from ribpath.scene import Sweep, label_names
from ribpath_compound import CompoundParams
from ribpath_compound.method import run_compound, shift_poses
from ribpath_compound.reconstruct import reconstruct

SPACING = (0.2, 0.2)
H = W = 120  # 24 mm square frames


def plane_sweep(step_mm: float, radius: float = 8.0, n: int | None = None):
    """Parallel frames (image x = world x, image y = world -z) moving along world y through a
    sphere of ``radius`` centred 12 mm deep; masks are the sphere's cross-sections."""
    n = n or int(2 * 11 / step_mm) + 1
    ys = np.linspace(-11, 11, n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    poses[:, :3, 3] = np.stack([np.full(n, -12.0), ys, np.zeros(n)], 1)
    cols, rows = np.meshgrid(np.arange(W) * SPACING[0], np.arange(H) * SPACING[1])
    x, z = cols - 12.0, -rows
    centre = np.array([0.0, 0.0, -12.0])
    masks = np.stack(
        [(x**2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2) <= radius**2 for y in ys]
    )
    images = np.where(masks, 200, 40).astype(np.uint8)
    return images, masks, poses, centre


def test_sphere_recovered_within_half_a_voxel() -> None:
    images, masks, poses, centre = plane_sweep(0.25)
    vol = reconstruct(images, masks, np.ones(len(masks), bool), poses, SPACING, voxel_mm=0.5)
    grid = pv.ImageData(dimensions=vol.shape[::-1], spacing=(0.5,) * 3, origin=vol.origin)
    grid.point_data["c"] = vol.cartilage.ravel()
    surf = grid.contour([0.5], scalars="c")
    radial = np.linalg.norm(np.asarray(surf.points) - centre, axis=1) - 8.0
    assert surf.n_points > 500
    assert abs(radial.mean()) < 0.25 and np.abs(radial).mean() < 0.25
    # intensities compound with the masks: inside bright, outside dark
    inside = vol.cartilage > 0.9
    assert vol.intensity[inside].mean() > 190 and vol.intensity[vol.cartilage < 0.1].max() <= 60


@pytest.mark.parametrize("interpolation", ["nearest", "linear"])
def test_bone_of_unknown_type_is_no_evidence_against_cartilage(interpolation: str) -> None:
    images, masks, poses, _ = plane_sweep(0.25)
    use = np.ones(len(masks), bool)
    unsure = masks & (np.arange(len(masks)) % 2 == 1)[:, None, None]  # every other frame
    kept = masks & ~unsure
    # as cartilage-free pixels the unsure frames halve the sphere's cartilage share; as
    # unknown they leave it whole, and the core marks what the sure frames saw
    said_no = reconstruct(images, kept, use, poses, SPACING, 0.5, interpolation, fill_mm=0)
    core = np.arange(len(masks)) % 2 == 0
    vol = reconstruct(
        images, kept, use, poses, SPACING, 0.5, interpolation, fill_mm=0, core=core, unknown=unsure
    )
    sphere = said_no.cartilage > 0
    assert np.median(said_no.cartilage[sphere]) <= 0.5
    assert np.median(vol.cartilage[sphere]) == 1.0
    assert vol.core[vol.cartilage > 0.5].mean() > 0.95


def test_hole_filling_leaves_no_empty_voxel_inside_the_swept_slab() -> None:
    images, masks, poses, _ = plane_sweep(1.2)  # frames 1.2 mm apart: gaps at 0.5 mm voxels
    use = np.ones(len(masks), bool)
    raw = reconstruct(images, masks, use, poses, SPACING, 0.5, fill_mm=0)
    vol = reconstruct(images, masks, use, poses, SPACING, 0.5, fill_mm=1.0)
    # the slab between the first and last frame, inside the frames' footprint
    z, y, x = np.meshgrid(*(np.arange(s) for s in vol.shape), indexing="ij")
    world = vol.origin + np.stack([x, y, z], -1) * 0.5
    slab = (
        (np.abs(world[..., 1]) < 10.5)
        & (world[..., 0] > -11.5)
        & (world[..., 0] < 11.5)
        & (world[..., 2] < -0.5)
        & (world[..., 2] > -23.5)
    )
    assert ((raw.hits == 0) & slab).sum() > 1000  # there were holes
    assert not ((vol.hits == 0) & ~vol.filled & slab).any()


@pytest.mark.parametrize("interpolation", ["nearest", "linear"])
def test_compounding_rules(interpolation: str) -> None:
    images, masks, poses, _ = plane_sweep(1.0, n=2)
    poses[1] = poses[0]  # two frames on one plane
    images[0], images[1] = 100, 200
    use = np.ones(2, bool)
    got = {}
    for rule in ("mean", "maximum", "latest"):
        if interpolation == "linear" and rule != "mean":
            with pytest.raises(ParamsError, match="compounding"):
                reconstruct(images, masks, use, poses, SPACING, 0.5, interpolation, rule)
            continue
        vol = reconstruct(images, masks, use, poses, SPACING, 0.5, interpolation, rule, 0)
        got[rule] = np.median(vol.intensity[vol.hits > 0])
    assert got["mean"] == pytest.approx(150, abs=1)
    if interpolation == "nearest":
        assert got["maximum"] == 200 and got["latest"] == 200
        images[0], images[1] = 200, 100
        vol = reconstruct(images, masks, use, poses, SPACING, 0.5, "nearest", "latest", 0)
        assert np.median(vol.intensity[vol.hits > 0]) == 100


def test_temporal_offset_shifts_poses_along_the_sweep() -> None:
    _, _, poses, _ = plane_sweep(0.5)
    times = np.arange(len(poses)) / 10.0
    moved = shift_poses(poses, times, 0.05)
    step = poses[1, :3, 3] - poses[0, :3, 3]
    assert np.allclose(moved[:-1, :3, 3] - poses[:-1, :3, 3], step / 2)


def _scene_inputs(images, masks, poses, classes=None):
    sweep = Sweep(images, poses, np.arange(len(images)) / 30.0, SPACING)
    mask_sweep = Sweep(masks.astype(np.uint8), poses, sweep.timestamps, SPACING)
    names = classes or ["cartilage"] * len(images)
    return {"sweep": sweep, "masks": mask_sweep, "classes": {"frame_class": names}}


def test_bad_input_is_refused_in_one_line() -> None:
    images, masks, poses, _ = plane_sweep(0.5)
    p = CompoundParams(min_cluster_points=10)
    short = _scene_inputs(images, masks, poses)
    short["masks"] = Sweep(
        masks[:-1].astype(np.uint8), poses[:-1], short["sweep"].timestamps[:-1], SPACING
    )
    with pytest.raises(DataError, match="us_masks: .* but the sweep has"):
        run_compound(short, p)
    bad = poses.copy()
    bad[3, :3, :3] *= 1.1
    with pytest.raises(DataError, match="pose of frame 3 is not rigid"):
        run_compound(_scene_inputs(images, masks, bad), p)
    with pytest.raises(DataError, match="no cartilage pixel"):
        run_compound(_scene_inputs(images, np.zeros_like(masks), poses), p)
    with pytest.raises(DataError, match="no frame is classed cartilage"):
        run_compound(_scene_inputs(images, masks, poses, ["rib"] * len(images)), p)
    with pytest.raises(DataError, match="frame classes for"):
        run_compound(_scene_inputs(images, masks, poses, ["cartilage"]), p)


@pytest.fixture(scope="module")
def patient():
    from ribpath.pipeline import run_source
    from ribpath.registry import Registry

    reg = Registry(only=["ribpath_phantom"])
    return run_source(reg, "phantom.patient", {"seed": 5, "frames": 1600, "bmode": False}, "test")


@pytest.fixture(scope="module")
def true_masks(patient):
    from ribpath_usseg import GroundTruthParams
    from ribpath_usseg.method import run_ground_truth

    inputs = {
        "sweep": patient.get("sweep").data,
        "gt_masks": patient.get("gt_sweep_masks").data,
        "gt_classes": patient.get("gt_sweep_classes").data,
    }
    seg = run_ground_truth(inputs, GroundTruthParams())
    return {**seg, "sweep": inputs["sweep"], "gt_surface": patient.get("gt_cartilage_surface").data}


def test_pus_from_true_masks_lies_on_the_true_cartilage_surface(patient, true_masks) -> None:
    out = run_compound(true_masks, CompoundParams())
    m = out["metrics"]
    assert m["chamfer_mm"] <= 0.6, m
    assert m["coverage"] >= 0.9, m
    cloud = out["points"]
    names = label_names(cloud)
    # the patient's left is robot -y in the phantom's set-up: left points lie at lower y
    lab, pts = np.asarray(cloud.point_data["label"]), np.asarray(cloud.points)
    ours = np.array([names[v] for v in lab])
    side = np.array([n[:1].upper() if n != "sternum" else "S" for n in ours])
    assert set(side) == {"L", "R", "S"}
    assert pts[side == "L", 1].mean() < pts[side == "S", 1].mean() < pts[side == "R", 1].mean()
    img = out["volume"]
    assert img.GetNumberOfComponentsPerPixel() == 3 and img.GetSpacing() == (0.5, 0.5, 0.5)
    # the lateral lines' named spaces name most points' cartilage, and name it right
    truth = patient.get("gt_cartilage_surface").data
    true_names = label_names(truth)
    gap, near = cKDTree(truth.points).query(pts)
    true = np.array([true_names[v] for v in np.asarray(truth.point_data["label"])[near]])
    levelled = np.char.str_len(ours) <= 3  # "L3" and the like, not "left" or "sternum"
    judged = levelled & (gap <= 2.0)
    assert levelled.sum() >= 0.8 * (side != "S").sum()
    assert (ours[judged] == true[judged]).mean() >= 0.99


def test_transition_frames_carry_pus_to_each_cartilage_end(patient, true_masks) -> None:
    plain = run_compound(true_masks, CompoundParams(transition_ends=False))
    out = run_compound(true_masks, CompoundParams())  # the default takes the ends
    # frames classed cartilage stop where the rib comes into view
    assert plain["metrics"]["lateral_reach"] < 0.9, plain["metrics"]
    assert out["metrics"]["lateral_reach"] >= 0.97, out["metrics"]
    # ... and where a cartilage meets the sternum
    assert out["metrics"]["sternal_gap"] < 0.5 * plain["metrics"]["sternal_gap"], (
        plain["metrics"],
        out["metrics"],
    )
    assert out["metrics"]["coverage"] >= 0.98, out["metrics"]
    assert out["diagnostics"]["transition_frames"] > 0 < out["diagnostics"]["extension_points"]
    # every added point is named by the cartilage it lies on
    cloud, truth = out["points"], patient.get("gt_cartilage_surface").data
    names, true_names = label_names(cloud), label_names(truth)
    ours = np.array([names[v] for v in np.asarray(cloud.point_data["label"])])
    gap, near = cKDTree(truth.points).query(cloud.points)
    true = np.array([true_names[v] for v in np.asarray(truth.point_data["label"])[near]])
    judged = (np.char.str_len(ours) <= 3) & (gap <= 2.0)
    assert (ours[judged] == true[judged]).mean() >= 0.99


def test_transition_pieces_join_the_one_cartilage_they_touch() -> None:
    from ribpath_compound.cloud import extend

    def line(x0: float, y: float, n: int = 30) -> np.ndarray:
        return np.column_stack([x0 + np.arange(n, dtype=float), np.full(n, y), np.zeros(n)])

    core = np.vstack([line(10, 0), line(10, 20), line(-40, 0)])  # L4, L5, R4
    labels = np.repeat([14, 15, 34], 30)
    rest = np.vstack(
        [
            line(41, 0, 10),  # L4's lateral end
            np.column_stack([np.full(18, 25.0), np.arange(1.0, 19.0) + 0.5, np.zeros(18)]),
            line(-9, 0, 18),  # R4 to L4 below the sternum: both sides
            line(100, 50, 5),  # touches nothing
        ]
    )
    got = extend(rest, core, labels, 3.0)
    assert (got[:10] == 14).all()
    assert (got[10:] == 0).all()  # the bridge of L4 and L5, the one across, the loose one
