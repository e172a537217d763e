"""The alignment's symmetry planes: found from a poor first guess, and kept by its fits."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import label_names
from ribpath_align.symmetry import (
    STERNUM,
    Partners,
    mirror_plane,
    part_code,
    planar_fit,
    planar_icp,
    side_of,
)
from tests.conftest import rotation


def _angle(u: np.ndarray, v: np.ndarray) -> float:
    return float(
        np.degrees(np.arccos(min(1.0, abs(u @ v) / np.linalg.norm(u) / np.linalg.norm(v))))
    )


def test_a_posed_mirror_symmetric_cloud_gives_back_its_plane_from_a_guess_25_degrees_off():
    """A ladder of slanted bars and its mirror image, posed: normal and offset come back."""
    rng = np.random.default_rng(5)
    # a ladder of slanted bars on the left (+x), mirrored onto the right
    t = rng.random(1500)
    level = rng.integers(0, 5, 1500)
    left = np.column_stack([10 + 60 * t, -5 * t**2, -25.0 * level - 15 * t])
    pts = np.concatenate([left, left * [-1, 1, 1]]) + rng.normal(0, 0.5, (3000, 3))
    sides = np.repeat([1, -1], 1500)
    pose = rotation(20, -10, 35)
    posed = pts @ pose.T + [40.0, -20.0, 300.0]
    truth = pose @ [1.0, 0, 0]
    guess = rotation(0, 0, 25) @ truth
    normal, offset, share = mirror_plane(posed, sides, guess, 8.0)
    assert _angle(normal, truth) < 0.5
    assert abs(offset - truth @ [40.0, -20.0, 300.0]) < 0.5
    assert share > 0.95


def test_the_phantom_s_sweep_like_cloud_mirrors_about_its_true_mid_sagittal_plane():
    """The sternal 60 % of each cartilage of a posed, deformed phantom, named by side as a
    compounded cloud is: the plane is within 1.5 degrees of the one its left and right
    cartilages' matching points (same fraction and angle) define."""
    reg = Registry(only={"ribpath_phantom"})
    surface = (
        run_source(reg, "phantom.patient", {"seed": 45, "frames": 0, "yaw_deg": 60.0})
        .get("gt_cartilage_surface")
        .data
    )
    names, lab = label_names(surface), np.asarray(surface.point_data["label"])
    frac, ang = np.asarray(surface.point_data["fraction"]), np.asarray(surface.point_data["angle"])
    pts = np.asarray(surface.points)
    diffs = []
    for v, n in names.items():
        if n[:1] == "L" and n[1:].isdigit():
            r = next(k for k, m in names.items() if m == "R" + n[1:])
            a, b = lab == v, lab == r
            key = np.column_stack([100 * frac, 10 * np.cos(ang), 10 * np.sin(ang)])
            mirrored = key * [1, 1, -1]
            diffs.append(pts[a] - pts[b][cKDTree(mirrored[b]).query(key[a])[1]])
    d = np.concatenate(diffs)
    truth = np.linalg.svd(d, full_matrices=False)[2][0]
    keep = frac < 0.6
    sides = np.array([{"L": 1, "R": -1}.get(names[v][:1], 0) for v in lab])[keep]
    thinnest = np.linalg.svd(pts[keep] - pts[keep].mean(axis=0), full_matrices=False)[2][2]
    guess = Rotation.from_rotvec(np.radians(20) * thinnest).apply(truth)  # turned in the chest
    normal, _, _ = mirror_plane(pts[keep], sides, guess, 8.0)
    assert _angle(normal, truth) < 1.5


def test_the_planar_fit_and_its_icp_recover_a_turn_about_the_first_axis_and_a_shift():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(200, 3)) * [30, 20, 5]
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation(12, 0, 0), [3.0, -4.0, 5.0]
    b = a @ m[:3, :3].T + m[:3, 3]
    fit = planar_fit(a, b)
    assert np.allclose(fit, m, atol=1e-9)
    start = np.eye(4)
    start[:3, 3] = [0, 2.0, -2.0]
    assert np.abs(planar_icp(a, b, start, 20.0, 50) - m).max() < 1e-3


def test_a_named_point_pairs_only_within_its_part_and_an_unnamed_one_with_any():
    cloud = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0]])
    partners = Partners(cloud, np.array([1, -1, STERNUM]))
    probe = np.array([[9.0, 0, 0], [9.0, 0, 0], [9.0, 0, 0], [9.0, 0, 0]])
    dist, idx = partners.query(probe, np.array([1, -1, STERNUM, 0]), 15.0)
    assert idx.tolist() == [0, 1, 2, 1] and np.allclose(dist, [9, 1, 11, 1])
    # beyond the gate: no partner, however near a point of another part lies
    assert partners.share(probe[:1], np.array([1]), 5.0) == 0.0
    # a part the cloud does not name pairs freely (a cloud without a sternum)
    plain = Partners(cloud[:2], np.array([1, -1]))
    assert plain.query(probe[:1], np.array([STERNUM]), 15.0)[1].tolist() == [1]


def test_a_named_cartilage_level_pairs_with_its_own_or_one_of_unknown_level_on_its_side():
    # left cartilage 3, left cartilage 4, left of unknown level, right cartilage 3
    cloud = np.array([[0.0, 0, 0], [10.0, 0, 0], [30.0, 0, 0], [9.5, 0, 0]])
    parts = np.array([part_code(1, 3), part_code(1, 4), part_code(1), part_code(-1, 3)])
    partners = Partners(cloud, parts)
    probe = np.full((3, 3), [9.0, 0, 0])
    got = partners.query(probe, np.array([part_code(1, 3), part_code(1), part_code(1, 5)]), 50)
    # cartilage 3 skips the nearer cartilage 4 and the right side; a left point of unknown
    # level takes any left one; a level the cloud lacks takes the side's unknown-level points
    assert got[1].tolist() == [0, 1, 2]
    assert side_of(parts).tolist() == [1, 1, 1, -1]
