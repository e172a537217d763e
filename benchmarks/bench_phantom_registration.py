"""Coarse alignment and registration on phantom template/patient pairs, scored at the waypoints.

    python benchmarks/bench_phantom_registration.py --pairs 10 --poses 50

The template cloud is the template's true cartilage 2-5 and sternum surface (as P_ct would be);
the patient cloud is what a compounded sweep gives of the patient's: the cartilages out to 85 %
of their length (the lateral ends are beyond the scan), half the points, 0.5 mm noise and 3 %
outliers, in the robot frame. Each template waypoint is moved by
the method's transform (``transform.apply``) and compared with the patient's true waypoint.
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
import pyvista as pv

from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import label_names, labelled_points


def patient_view(surface: pv.PolyData, rng: np.random.Generator) -> pv.PolyData:
    """The part of the true surface a sweep images, noisy, with outliers."""
    fraction = np.asarray(surface.point_data["fraction"])
    keep = (fraction < 0.85) & (rng.random(len(fraction)) < 0.5)
    pts = np.asarray(surface.points)[keep] + rng.normal(0, 0.5, (keep.sum(), 3))
    labels = np.asarray(surface.point_data["label"])[keep]
    n_out = int(0.03 * len(pts))
    lo, hi = pts.min(0), pts.max(0)
    pts = np.concatenate([pts, rng.uniform(lo, hi, (n_out, 3))])
    labels = np.concatenate([labels, np.full(n_out, labels[0])])
    return labelled_points(pts, labels, label_names(surface))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--poses", type=int, default=50)
    ap.add_argument(
        "--methods",
        default="registration.icp,registration.nicp,registration.cpd,registration.keypoint-graph,"
        "registration.dense-graph",
    )
    ap.add_argument("--dense-seeds", type=int, default=5, help="dense-graph seeds for the SD")
    args = ap.parse_args()
    reg = Registry(
        only={
            "ribpath_phantom",
            "ribpath_align",
            "ribpath_reg_icp",
            "ribpath_reg_nicp",
            "ribpath_reg_cpd",
            "ribpath_reg_dense_graph",
            "ribpath_reg_keypoint_graph",
        }
    )
    align = reg.method("alignment.sternum-pca")
    methods = [reg.method(m) for m in args.methods.split(",")]
    rng = np.random.default_rng(0)

    def source(kind: str, seed: int, **extra):
        values = {"seed": seed, **extra}
        if kind == "patient":
            values["frames"] = 0
        return run_source(reg, f"phantom.{kind}", values)

    def run(method, inputs):
        out, seconds = reg.run_method(method, inputs, reg.make_params(method, {}, "b"), "b")
        return out, seconds

    # coarse alignment over many poses (any yaw)
    template = source("template", 500, spacing_mm=4.0)
    moving = template.get("gt_cartilage_surface").data
    wp_t = template.get("gt_waypoints").data.positions
    align_err = []
    for i in range(args.poses):
        patient = source("patient", 600 + i, yaw_deg=180.0)
        fixed = patient_view(patient.get("gt_cartilage_surface").data, rng)
        out, _ = run(align, {"moving": moving, "fixed": fixed})
        wp_p = patient.get("gt_waypoints").data.positions
        align_err.append(np.linalg.norm(out["transform"].apply(wp_t) - wp_p, axis=1).mean())
    align_err = np.array(align_err)

    results = {m.id: [] for m in methods}
    seconds = {m.id: [] for m in methods}
    dense = reg.method("registration.dense-graph")
    seed_means = {s: [] for s in range(args.dense_seeds)}
    for i in range(args.pairs):
        template = source("template", 700 + 2 * i, spacing_mm=4.0)
        patient = source("patient", 701 + 2 * i)
        moving = template.get("gt_cartilage_surface").data
        fixed = patient_view(patient.get("gt_cartilage_surface").data, rng)
        wp_t = template.get("gt_waypoints").data.positions
        wp_p = patient.get("gt_waypoints").data.positions
        initial, _ = run(align, {"moving": moving, "fixed": fixed})
        results.setdefault("alignment only", []).append(
            np.linalg.norm(initial["transform"].apply(wp_t) - wp_p, axis=1)
        )
        seconds.setdefault("alignment only", []).append(0.0)
        for m in methods:
            out, sec = run(m, {"moving": moving, "fixed": fixed, "initial": initial["transform"]})
            results[m.id].append(np.linalg.norm(out["transform"].apply(wp_t) - wp_p, axis=1))
            seconds[m.id].append(sec)
        for s in seed_means:
            inputs = {"moving": moving, "fixed": fixed, "initial": initial["transform"]}
            out, _ = reg.run_method(dense, inputs, reg.make_params(dense, {"seed": s}, "b"), "b")
            seed_means[s].append(np.linalg.norm(out["transform"].apply(wp_t) - wp_p, axis=1))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(
        f"alignment.sternum-pca over {args.poses} poses (tilt 15 deg, any yaw): waypoint error "
        f"mean {align_err.mean():.1f} mm, median {np.median(align_err):.1f}, max "
        f"{align_err.max():.1f}; success (< 20 mm) {np.mean(align_err < 20):.0%}"
    )
    print(f"\n{args.pairs} pairs, 18 waypoints each, from the coarse alignment:\n")
    print("| method | mean (mm) | SD | max | seconds |\n|---|---|---|---|---|")
    for mid, errs in results.items():
        e = np.concatenate(errs)
        print(
            f"| {mid} | {e.mean():.2f} | {e.std():.2f} | {e.max():.2f} | "
            f"{np.mean(seconds[mid]):.2f} |"
        )
    if args.dense_seeds:
        print("\n" + _seed_line(seed_means))


def _seed_line(seed_means: dict) -> str:
    means = [np.concatenate(v).mean() for v in seed_means.values() if v]
    return (
        f"registration.dense-graph over seeds {list(seed_means)}: mean "
        f"{', '.join(f'{m:.2f}' for m in means)} mm; SD of the mean {np.std(means):.3f} mm"
    )


if __name__ == "__main__":
    main()
