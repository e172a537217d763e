"""A phantom template/patient pair for the registration tests: the template's true surface,
the part of the patient's a sweep images (by default the sternal 85 % of each cartilage, as
P_us without the transition frames' ends; half the points, 0.5 mm noise), and the coarse
alignment between them."""

from __future__ import annotations

import numpy as np

from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import label_names, labelled_points
from tests.conftest import phantom_truth


def phantom_pair(sides_only: bool = False, reach: float = 0.85) -> dict:
    """``sides_only``: the patient cloud names only left / right / sternum, as P_us does;
    ``reach``: the sternal share of each cartilage the patient cloud keeps."""
    reg = Registry(only=["ribpath_phantom", "ribpath_align"])
    template = phantom_truth(700)
    patient = run_source(reg, "phantom.patient", {"seed": 701, "frames": 0})
    surface = patient.get("gt_cartilage_surface").data
    rng = np.random.default_rng(0)
    keep = (np.asarray(surface.point_data["fraction"]) < reach) & (
        rng.random(surface.n_points) < 0.5
    )
    pts = np.asarray(surface.points)[keep] + rng.normal(0, 0.5, (keep.sum(), 3))
    labels, names = np.asarray(surface.point_data["label"])[keep], label_names(surface)
    if sides_only:
        labels = np.array([{"L": 1, "R": 2}.get(names[v][0], 3) for v in labels])
        names = {1: "left", 2: "right", 3: "sternum"}
    fixed = labelled_points(pts, labels, names)
    moving = template.get("gt_cartilage_surface").data
    align = reg.method("alignment.sternum-pca")
    initial, _ = reg.run_method(
        align, {"moving": moving, "fixed": fixed}, reg.make_params(align, {}, "t"), "t"
    )
    return {
        "moving": moving,
        "fixed": fixed,
        "initial": initial["transform"],
        "wp_t": template.get("gt_waypoints").data.positions,
        "wp_p": patient.get("gt_waypoints").data.positions,
    }


def waypoint_error(transform, pair: dict) -> float:
    """Mean distance (mm) of the moved template waypoints to the patient's."""
    return float(np.linalg.norm(transform.apply(pair["wp_t"]) - pair["wp_p"], axis=1).mean())
