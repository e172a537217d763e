"""The code behind ribpath_compound's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import SimpleITK as sitk
from scipy.spatial import cKDTree

from ribpath import DataError
from ribpath.geometry import interpolate_poses, nearest_distances
from ribpath.scene import Sweep, label_names
from ribpath.vocabulary import CARTILAGE_MASK, UNKNOWN_BONE_MASK
from ribpath_compound import CompoundParams

from .cloud import STERNUM, build_cloud
from .levels import levels
from .reconstruct import Volume, check_poses, reconstruct


def shift_poses(poses: np.ndarray, times: np.ndarray, offset_s: float) -> np.ndarray:
    """Poses at ``times + offset_s``: positions linearly, rotations by SLERP between frames."""
    return interpolate_poses(times, poses, np.clip(times + offset_s, times[0], times[-1]))


def _inputs(inputs: Mapping[str, Any]) -> tuple[Sweep, np.ndarray, np.ndarray, np.ndarray]:
    """The sweep, its cartilage masks, and its frames classed transition and cartilage."""
    sweep, masks, table = inputs["sweep"], inputs["masks"], inputs["classes"]
    if masks.frames.shape != sweep.frames.shape:
        raise DataError(
            f"us_masks: {masks.frames.shape[0]} frames of {masks.frames.shape[1:]} but the "
            f"sweep has {sweep.frames.shape[0]} of {sweep.frames.shape[1:]}"
        )
    names = table.get("frame_class") if isinstance(table, dict) else None
    if not isinstance(names, list) or len(names) != sweep.n_frames:
        got = len(names) if isinstance(names, list) else "no"
        raise DataError(f"us_classes: {got} frame classes for {sweep.n_frames} frames")
    if len(sweep.image_to_reference) != sweep.n_frames:
        raise DataError(f"sweep: {len(sweep.image_to_reference)} poses for {sweep.n_frames} frames")
    check_poses(sweep.image_to_reference)
    core = np.array([n == "cartilage" for n in names])
    if not core.any():
        raise DataError("us_classes: no frame is classed cartilage, so nothing builds P_us")
    cart = masks.frames == CARTILAGE_MASK
    if not cart[core].any():
        raise DataError(
            f"us_masks: no cartilage pixel (value 1) in the {int(core.sum())} frames classed "
            "cartilage"
        )
    return sweep, cart, np.array([n == "transition" for n in names]), core


def volume_image(vol: Volume) -> sitk.Image:
    """A 3-component uint8 image: intensity, cartilage (0-255 share), alpha (255 measured,
    128 filled, 0 not reached), like PLUS's output with its alpha channel."""
    alpha = np.where(vol.hits > 0, 255, np.where(vol.filled, 128, 0)).astype(np.uint8)
    channels = [
        np.clip(np.rint(vol.intensity), 0, 255).astype(np.uint8),
        np.clip(np.rint(vol.cartilage * 255), 0, 255).astype(np.uint8),
        alpha,
    ]
    img = sitk.GetImageFromArray(np.stack(channels, -1), isVector=True)
    img.SetSpacing((vol.spacing,) * 3)
    img.SetOrigin(tuple(vol.origin))
    return img


BEYOND_MM = 5.0  # P_us points farther from the truth belong to cartilage it does not hold (1, 6+)


def facing(points: np.ndarray, up: np.ndarray, depth_mm: float = 15.0) -> np.ndarray:
    """Points of a surface the beam meets first: no other surface point lies 1 to
    ``depth_mm`` above them (towards the probe) within 0.75 mm of the beam line."""
    tree = cKDTree(points)
    hidden = np.zeros(len(points), bool)
    for k in np.arange(1.0, depth_mm + 0.5, 0.5):
        hidden |= tree.query(points + k * up, distance_upper_bound=0.75)[0] < np.inf
    return ~hidden


def against_truth(
    cloud: Any, vol: Volume, truth: Any, up: np.ndarray, coverage_mm: float
) -> dict[str, float]:
    """Chamfer and coverage of P_us against the true cartilage 2-5 surface the probe scanned:
    its probe-facing part (``facing``) in voxels the compounded frames reached. P_us points over
    ``BEYOND_MM`` from it lie on cartilages the truth leaves out (1, 6, 7 near the sweep lines):
    their share is reported, and the Chamfer is taken over the rest. Where the truth carries
    each point's ``fraction`` along its cartilage (0 at the sternum), ``lateral_reach`` is the
    least share of its length P_us reaches on any cartilage, and ``sternal_gap`` the largest
    share, from the sternal end, that P_us misses."""
    names = label_names(truth) if "label_names" in truth.field_data else {}
    values = [v for v, n in names.items() if n != "sternum"]
    t = np.asarray(truth.points, float)
    keep = np.ones(len(t), bool)
    if values:
        keep = np.isin(np.asarray(truth.point_data["label"]), values)
        t = t[keep]
    idx = np.rint((t - vol.origin) / vol.spacing).astype(int)[:, ::-1]
    inside = np.all((idx >= 0) & (idx < np.array(vol.shape)), axis=1)
    scanned = np.zeros(len(t), bool)
    scanned[inside] = vol.cartilage_hits[tuple(idx[inside].T)] > 0
    scanned &= facing(t, up)
    lab = np.asarray(cloud.point_data["label"])
    pus = np.asarray(cloud.points)[lab != STERNUM]
    if not scanned.any():
        return {"truth_scanned_points": 0.0}
    to_truth = nearest_distances(pus, t)
    on = to_truth <= BEYOND_MM
    from_truth = nearest_distances(t[scanned], pus)
    reach = {}
    if values and "fraction" in truth.point_data:
        label = np.asarray(truth.point_data["label"])[keep]
        fraction = np.asarray(truth.point_data["fraction"])[keep]
        gap, near = cKDTree(t).query(pus)
        on_one = gap <= coverage_mm
        seen = [fraction[near[on_one & (label[near] == v)]] for v in values]
        reach = {
            "lateral_reach": min(_reach(f) for f in seen),
            "sternal_gap": max(_gap(f) for f in seen),
        }
    return {
        "chamfer_mm": float((to_truth[on].mean() + from_truth.mean()) / 2),
        "pus_to_truth_mm": float(to_truth[on].mean()),
        "pus_beyond_truth_share": float(1 - on.mean()),
        "truth_to_pus_mm": float(from_truth.mean()),
        "coverage": float((from_truth <= coverage_mm).mean()),
        "truth_scanned_points": float(scanned.sum()),
        "truth_scanned_share": float(scanned.mean()),
        **reach,
    }


def _reach(fraction: np.ndarray) -> float:
    """How far out along its cartilage P_us reaches: the 99.5th percentile of the true
    fractions at its points (a few stray points aside); 0 where none lies on it."""
    return float(np.percentile(fraction, 99.5)) if len(fraction) else 0.0


def _gap(fraction: np.ndarray) -> float:
    """How much of its cartilage's sternal end P_us misses: the 0.5th percentile of the true
    fractions at its points; 1 where none lies on it."""
    return float(np.percentile(fraction, 0.5)) if len(fraction) else 1.0


def run_compound(inputs: Mapping[str, Any], p: CompoundParams) -> dict[str, Any]:
    """Reconstruct the sweep and extract P_us (scored when the scene has the true surface)."""
    sweep, cart, transition, core = _inputs(inputs)
    use = core | transition if p.transition_ends else core
    # a segmenter unsure of a bone's type (CUS-Net on transition frames) says nothing of cartilage
    unknown = inputs["masks"].frames == UNKNOWN_BONE_MASK if p.transition_ends else None
    poses = sweep.image_to_reference
    if p.temporal_offset_ms:
        poses = shift_poses(poses, sweep.timestamps, p.temporal_offset_ms / 1000)
    vol = reconstruct(
        sweep.frames,
        cart,
        use,
        poses,
        sweep.spacing,
        p.voxel_mm,
        p.interpolation,
        p.compounding,
        p.fill_mm,
        core=core,
        unknown=unknown,
    )
    left = np.asarray(p.patient_left, float)
    if not np.linalg.norm(left) > 0:
        raise DataError("patient_left: must be a non-zero direction")
    up = -poses[core, :3, 1].mean(0)  # towards the probe: against the beam (image rows)
    up /= np.linalg.norm(up)
    head = np.cross(up, left)  # LPS: superior = left x posterior
    cloud, rep = build_cloud(
        vol,
        p.point_spacing_mm,
        p.dbscan_eps_mm,
        p.dbscan_min_samples,
        p.min_cluster_points,
        left / np.linalg.norm(left),
        up,
        p.seed,
        lambda pts: levels(pts, sweep, poses, head),
    )
    truth = inputs.get("gt_surface")
    metrics = against_truth(cloud, vol, truth, up, p.coverage_mm) if truth is not None else {}
    return {
        "volume": volume_image(vol),
        "points": cloud,
        "metrics": metrics,
        "diagnostics": {
            "frames": int(sweep.n_frames),
            "cartilage_frames": int(core.sum()),
            "transition_frames": int((use & ~core).sum()),  # compounded
            "grid": list(vol.shape[::-1]),
            "voxels_reached": int((vol.hits > 0).sum()),
            "voxels_filled": int(vol.filled.sum()),
            **vars(rep),
        },
        "meta": {"volume": {"components": "intensity cartilage alpha"}},
    }
