"""Non-rigid CPD on dense clouds whose every point has its partner: the development clouds of
``registration.cpd``'s fine level (docs/benchmarks.md), apart from the face clouds it is judged on.

    python benchmarks/cpd_dense_surfaces.py [--seeds 1,2,3] [--points 23728]

Each seed is a pyvista random-hills surface scaled to the face clouds' extent (217 x 161 x 125
mm), ``--points`` points drawn from it with 0.2 mm noise, moved by a smooth warp (three sines of
3-6 mm, about 100 mm long, random directions and phases); row i of the two clouds corresponds.
probreg's bunny clouds (8,171 points, rows corresponding) come last. Every cloud is fitted by
``cpd_nonrigid`` with ``registration.cpd``'s defaults, all points at once (the fine level over
every point, from a coarse level of 2,000); it prints the row error (the mean distance of each
moved point to its partner) before and after, the largest one, and the seconds; then the row
error of a fit on ``--subsample`` random rows of both clouds (rows still corresponding, as
``bench_cpd.py``'s peers get), and the full fit's error over that one's.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pyvista as pv

from ribpath_reg_cpd import CpdParams
from ribpath_reg_cpd.cpd import cpd_nonrigid

PEERS = Path(__file__).resolve().parents[2] / "shared" / "data" / "peers"
EXTENT = np.array([217.0, 161.0, 125.0])  # the face clouds' (mm)


def hills(seed: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """A random-hills surface of ``count`` noisy points and the same points warped smoothly."""
    rng = np.random.default_rng(seed)
    surface = pv.ParametricRandomHills(
        number_of_hills=12,
        hill_x_variance=3,
        hill_y_variance=3,
        hill_amplitude=2,
        random_seed=seed,
        u_res=200,
        v_res=200,
    )
    points = np.asarray(surface.points, float)
    points = (points - points.mean(0)) * (EXTENT / np.ptp(points, 0))
    moving = points[rng.choice(len(points), count)] + rng.normal(0, 0.2, (count, 3))
    fixed = moving + rng.uniform(3, 6, 3) * np.sin(
        moving @ rng.normal(0, 1 / 60, (3, 3)) + rng.uniform(0, 2 * np.pi, 3)
    )
    return moving, fixed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--points", type=int, default=23728)
    ap.add_argument("--subsample", type=int, default=1500)
    args = ap.parse_args()
    names = ("beta", "lam", "w", "max_iterations", "tolerance", "max_points", "rank")
    fit_args = {k: getattr(CpdParams(), k) for k in names}
    clouds = {f"hills {s}": hills(int(s), args.points) for s in args.seeds.split(",")}
    clouds["probreg bunny"] = tuple(
        np.loadtxt(PEERS / f"probreg-bunny-{end}.txt") for end in ("x", "y")
    )
    print(
        "| cloud | points | row error before | after | largest after | seconds "
        f"| {args.subsample:,} rows: after | full / subsample |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, (moving, fixed) in clouds.items():
        start = time.perf_counter()
        fit = cpd_nonrigid(moving, fixed, **fit_args)
        seconds = time.perf_counter() - start
        error = np.linalg.norm(fit(moving) - fixed, axis=1)
        before = np.linalg.norm(moving - fixed, axis=1).mean()
        rows = np.random.default_rng(0).choice(len(moving), args.subsample, replace=False)
        small = cpd_nonrigid(moving[rows], fixed[rows], **fit_args)
        sub = np.linalg.norm(small(moving[rows]) - fixed[rows], axis=1).mean()
        print(
            f"| {name} | {len(moving):,} | {before:.3f} | {error.mean():.3f} "
            f"| {error.max():.2f} | {seconds:.1f} | {sub:.3f} | {error.mean() / sub:.2f} |"
        )


if __name__ == "__main__":
    main()
