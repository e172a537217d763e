"""The code behind ribpath_phantom's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import SimpleITK as sitk

from ribpath.scene import Node
from ribpath_phantom import PatientParams, PhantomParams

from .anatomy import Anatomy, SmoothField, body_to_robot, label_names, sample_subject
from .ct import render_ct
from .sweep import simulate_sweep
from .truth import cartilage_surface, waypoints


def make_anatomy(seed: int, variation: float = 1.0, deformation_mm: float = 3.0) -> Anatomy:
    """The anatomy of subject ``seed`` in its body frame."""
    rng = np.random.default_rng([seed, 0])
    subject = sample_subject(rng, variation)
    return Anatomy(subject, SmoothField.sample(rng, deformation_mm))


def _posed(img: sitk.Image, pose: np.ndarray) -> sitk.Image:
    """The same voxels, placed in another frame through the image geometry (no resampling)."""
    r, t = pose[:3, :3], pose[:3, 3]
    img.SetOrigin(tuple(float(v) for v in r @ np.array(img.GetOrigin()) + t))
    img.SetDirection(tuple(float(v) for v in r.reshape(-1)))
    return img


def _nodes(
    p: PhantomParams, anatomy: Anatomy, frame: str, pose: np.ndarray, with_ct: bool, prefix: str
) -> list[Node]:
    table = {**anatomy.subject.table(), "seed": p.seed, "pose": pose.round(9).tolist()}
    nodes = [
        Node("gt_cartilage_surface", "points", cartilage_surface(anatomy, pose), frame),
        Node("gt_waypoints", "path", waypoints(anatomy, pose), frame),
        Node("gt_anatomy", "table", table),
    ]
    if with_ct:
        ct, labels = render_ct(anatomy, p.spacing_mm, np.random.default_rng([p.seed, 2]), p.noise)
        meta = {"units": "HU", "space": "LPS"}
        nodes.insert(0, Node(f"{prefix}ct", "image", _posed(ct, pose), frame, meta))
        names = {str(k): v for k, v in label_names().items()}
        nodes.insert(
            1, Node("gt_labels", "labelmap", _posed(labels, pose), frame, {"labels": names})
        )
    return nodes


def run_template(inputs: Mapping[str, Any], p: PhantomParams) -> dict[str, Any]:
    """A CT template scene: CT in HU, labelmap, true cartilage surfaces, the 18 waypoints."""
    anatomy = make_anatomy(p.seed, p.variation, p.deformation_mm)
    return {"nodes": _nodes(p, anatomy, "template", np.eye(4), True, "")}


def run_patient(inputs: Mapping[str, Any], p: PatientParams) -> dict[str, Any]:
    """A patient in the robot frame at a random rigid pose, with its ground truth and sweep."""
    pose = body_to_robot(np.random.default_rng([p.seed, 1]), p.tilt_deg, p.yaw_deg)
    anatomy = make_anatomy(p.seed, p.variation, p.deformation_mm)
    nodes = _nodes(p, anatomy, "patient", pose, p.ct, "patient_")
    if p.frames:
        rng = np.random.default_rng([p.seed, 3])
        sim = simulate_sweep(
            anatomy,
            pose,
            p.frames,
            rng,
            pressure_mm=rng.uniform(0, p.pressure_mm),
            temporal_offset_s=p.temporal_offset_ms / 1000,
            noise_mm=p.tracking_noise_mm,
            noise_deg=p.tracking_noise_deg,
            tracking_rng=np.random.default_rng([p.seed, 4]),
            images=p.bmode,
        )
        nodes += [
            Node("sweep", "sweep", sim.sweep, "patient"),
            Node("gt_sweep_masks", "sweep", sim.masks, "patient"),
            Node("gt_sweep_classes", "table", sim.classes),
        ]
    return {"nodes": nodes}
