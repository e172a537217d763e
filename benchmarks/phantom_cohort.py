"""Spread of the phantom cohort: sampled parameters, measured anatomy, rigid-only residuals.

    python benchmarks/phantom_cohort.py --subjects 50 --pairs 20

Prints Markdown tables (used in docs/phantom.md).
"""

from __future__ import annotations

import argparse

import numpy as np

from ribpath.geometry import kabsch
from ribpath_phantom.method import make_anatomy
from ribpath_phantom.truth import SPACES, cartilage_surface, waypoints


def measured(anatomy) -> dict[str, float]:
    """Anatomy as a radiologist would measure it."""
    t, s = anatomy.tubes, anatomy.subject
    out = {f"cartilage {k} length (mm)": t[f"cartilage_L{k}"].length for k in (2, 4, 5, 6)}
    out["sternum length (mm)"] = t["sternum"].length
    out["sternal body width (mm)"] = 2 * float(
        np.median(
            t["sternum"].half_height[
                (t["sternum"].arclength > anatomy.manubrium_mm)
                & (t["sternum"].arclength < anatomy.manubrium_mm + anatomy.body_mm)
            ]
        )
    )
    out["torso width (mm)"] = s.torso_width_mm
    out["torso depth (mm)"] = s.torso_depth_mm
    out["subcutaneous fat (mm)"] = s.fat_mm
    gaps = []
    for side in "LR":
        for (a, b), n in SPACES.items():
            f = (2 * np.arange(1, n + 1) - 1) / (2 * n)
            ca, cb = t[f"cartilage_{side}{a}"].at(f), t[f"cartilage_{side}{b}"].at(f)
            gaps.append(np.linalg.norm(ca[0] - cb[0], axis=1) - ca[3] - cb[3])
    out["intercostal gap at waypoints (mm)"] = float(np.mean(np.concatenate(gaps)))
    return out


def table(rows: list[dict[str, float]], title: str) -> str:
    lines = [f"| {title} | mean | SD | min | max |", "|---|---|---|---|---|"]
    for key in rows[0]:
        v = np.array([r[key] for r in rows])
        lines.append(f"| {key} | {v.mean():.2f} | {v.std():.2f} | {v.min():.2f} | {v.max():.2f} |")
    return "\n".join(lines)


def rigid_residuals(pairs: int, first_seed: int) -> np.ndarray:
    errors = []
    for i in range(pairs):
        a, b = make_anatomy(first_seed + 2 * i), make_anatomy(first_seed + 2 * i + 1)
        fit = kabsch(cartilage_surface(a, np.eye(4)).points, cartilage_surface(b, np.eye(4)).points)
        wa, wb = waypoints(a, np.eye(4)).positions, waypoints(b, np.eye(4)).positions
        errors.append(np.linalg.norm(wa @ fit[:3, :3].T + fit[:3, 3] - wb, axis=1))
    return np.array(errors)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=50)
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args()
    anatomies = [make_anatomy(args.seed + i) for i in range(args.subjects)]
    keys = (
        "scale",
        "rib_slope",
        "intercostal",
        "sternum_length",
        "sternum_width",
        "asymmetry",
        "cartilage_factor_4",
        "rib_height_mm",
        "cartilage_height_mm",
        "age",
        "noise_hu",
    )
    params = [{k: a.subject.table()[k] for k in keys} for a in anatomies]
    print(f"Sampled parameters, {args.subjects} seeds from {args.seed}:\n")
    print(table(params, "parameter"))
    print(f"\nMeasured anatomy, same {args.subjects} subjects:\n")
    print(table([measured(a) for a in anatomies], "measure"))
    err = rigid_residuals(args.pairs, args.seed + 10_000)
    per_pair = err.mean(axis=1)
    print(
        f"\nRigid-only (Kabsch on true correspondences), {args.pairs} pairs: waypoint error "
        f"mean {err.mean():.2f} mm, SD {err.std():.2f}, per-pair means "
        f"{per_pair.min():.2f}-{per_pair.max():.2f} mm (median {np.median(per_pair):.2f}), "
        f"max {err.max():.2f} mm"
    )
    print("per-pair means (mm): " + ", ".join(f"{v:.1f}" for v in per_pair))


if __name__ == "__main__":
    main()
