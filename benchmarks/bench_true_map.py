"""The floor that planning and transfer leave: the cohort's path error through the true map.

    python benchmarks/bench_true_map.py --seed 3 [--templates 5 --patients 2] [--cache C]

Each template and patient is prepared as ``ribpath benchmark`` prepares them (CT extraction,
planning; the true masks, compounding); with ``--cache`` they are read from, or prepared
into, ``C/seed-S`` as ``bench_alignment.py`` keeps them (a benchmark's ``prepared/`` folder
will do). Instead of a registration, the template -> patient map is the phantom's own: a
thin-plate spline (SciPy ``RBFInterpolator``) through the dense correspondences of the two
true surfaces (row ``i`` of both is one anatomical point). The planned path goes through the
usual transfer and evaluation, so what is left is the error of planning on P_ct and of the
20 mm sphere transfer, not of any registration method.

It also checks each patient's true waypoints themselves with the evaluation's probe: how many
are in the window, and how many of those a slide of 1 or 2 mm along or across the space takes
out of it (the registration's own error is about that).
"""

from __future__ import annotations

import argparse
from pathlib import Path as FsPath

import numpy as np
from bench_alignment import prepared
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from ribpath.scene import DisplacementFieldTransform, Scene
from ribpath_cohort.benchmark import Cohort, prepare_patient, prepare_template, transfer_with
from ribpath_path.evaluate import score_path
from ribpath_path.params import EvaluationParams
from ribpath_path.window import Probe, check, probe_frame

SLIDES_MM = (1.0, 2.0)  # the dense graph's error is about this across and along the space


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


def margin(tree: cKDTree, w, probe: Probe, axis: int) -> float:
    """How far (mm, in 0.5 mm steps up to the largest of SLIDES_MM) the probe at a true
    waypoint slides along its aperture (axis 0) or across it (axis 1), either way, before it
    leaves the window; inf if it stays in."""
    aperture = np.asarray(w.attrs["aperture"], float)
    step = probe_frame(w.direction, aperture)[axis]
    for d in np.arange(0.5, max(SLIDES_MM) + 0.01, 0.5):
        for sign in (1, -1):
            moved = w.position + sign * d * step
            if check(tree, moved, w.direction, aperture, probe).status != "in":
                return float(d)
    return float("inf")


def own_window(truth, surface: np.ndarray, probe: Probe) -> tuple[int, np.ndarray]:
    """Over a patient's own true waypoints, as the evaluation judges them (``truth_window``):
    how many are judged, and for each one in the window its margins (mm) along and across the
    space."""
    rows = score_path(truth, truth, surface, probe)["waypoints"]
    inside = {r["id"] for r in rows if r.get("truth_window") == "in"}
    tree = cKDTree(surface)
    margins = [
        (margin(tree, w, probe, 0), margin(tree, w, probe, 1))
        for w in truth.waypoints
        if w.id in inside
    ]
    return sum("truth_window" in r for r in rows), np.asarray(margins).reshape(-1, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--templates", type=int, default=5)
    ap.add_argument("--patients", type=int, default=2)
    ap.add_argument("--cache", type=FsPath, help="folder of prepared scenes (seed-S inside)")
    a = ap.parse_args()
    c = Cohort.of(a.seed, a.templates, a.patients, methods=(), segmentations=())
    if a.cache is not None:
        kept = prepared(a.cache / f"seed-{a.seed}", a.seed, a.templates, a.patients)
        templates, patients = ({k: list(s) for k, s in d.items()} for d in kept)
    else:
        templates = {t: prepare_template(c, t)["nodes"] for t in c.templates}
        patients = {p: prepare_patient(c, p, "usseg.ground-truth")["nodes"] for p in c.patients}
    for p, pp in patients.items():
        scene = Scene(pp)
        judged, margins = own_window(
            scene.get("gt_waypoints").data,
            np.asarray(scene.get("gt_cartilage_surface").data.points),
            EvaluationParams().probe(),
        )
        out = [f"{(margins[:, axis] <= d).sum()} / {d:g} mm" for axis in (0, 1) for d in SLIDES_MM]
        print(
            f"patient {p}: its own true waypoints in the window {len(margins)} of {judged}; "
            f"of those, out of it after a slide along the space {out[0]}, {out[1]}; "
            f"across it {out[2]}, {out[3]}"
        )
    errors = []
    print("| template | patient | mean (mm) | max | in window |\n|---|---|---|---|---|")
    for t, tp in templates.items():
        for p, pp in patients.items():
            scene = Scene([*tp, *pp])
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
