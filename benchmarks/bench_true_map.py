"""The floor that planning and transfer leave: the cohort's path error through the true map.

    python benchmarks/bench_true_map.py --seed 3 [--templates 5 --patients 2]

Each template and patient is prepared as ``ribpath benchmark`` prepares them (CT extraction,
planning; the true masks, compounding). Instead of a registration, the template -> patient map
is the phantom's own: a thin-plate spline (SciPy ``RBFInterpolator``) through the dense
correspondences of the two true surfaces (row ``i`` of both is one anatomical point). The
planned path goes through the usual transfer and evaluation, so what is left is the error of
planning on P_ct and of the 20 mm sphere transfer, not of any registration method.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.interpolate import RBFInterpolator

from ribpath.scene import DisplacementFieldTransform, Scene
from ribpath_cohort.benchmark import Cohort, prepare_patient, prepare_template, transfer_with


def true_map(template: np.ndarray, patient: np.ndarray, count: int = 4000):
    """Point map through the corresponding rows of two true surfaces."""
    rows = np.arange(0, len(template), max(1, len(template) // count))
    spline = RBFInterpolator(
        template[rows],
        patient[rows] - template[rows],
        kernel="thin_plate_spline",
        neighbors=64,
        smoothing=1.0,
    )
    return lambda q: np.asarray(q, float) + spline(np.asarray(q, float))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--templates", type=int, default=5)
    ap.add_argument("--patients", type=int, default=2)
    a = ap.parse_args()
    c = Cohort.of(a.seed, a.templates, a.patients, methods=(), segmentations=())
    templates = {t: prepare_template(c, t) for t in c.templates}
    patients = {p: prepare_patient(c, p, "usseg.ground-truth") for p in c.patients}
    errors = []
    print("| template | patient | mean (mm) | max | in window |\n|---|---|---|---|---|")
    for t, tp in templates.items():
        for p, pp in patients.items():
            scene = Scene([*tp["nodes"], *pp["nodes"]])
            warp = true_map(
                np.asarray(scene.get("template_gt_cartilage_surface").data.points),
                np.asarray(scene.get("gt_cartilage_surface").data.points),
            )
            pts = np.asarray(scene.get("cartilage_points").data.points)
            field = DisplacementFieldTransform.from_function(
                warp, pts.min(0) - 15, pts.max(0) + 15, 4.0
            )
            transfer_with(c, scene, field)
            table = scene.get("evaluation").data
            err = table["path_error_mm"]
            errors += err["per_waypoint"]
            print(
                f"| {t} | {p} | {err['mean']:.2f} | {err['max']:.2f} | "
                f"{100 * table['in_window_rate']:.0f}% |"
            )
    print(
        f"\ntrue map, {len(errors)} waypoints: mean {np.mean(errors):.2f} mm, "
        f"median {np.median(errors):.2f}, max {np.max(errors):.2f}"
    )


if __name__ == "__main__":
    main()
