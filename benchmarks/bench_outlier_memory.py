"""Peak memory and accuracy of the non-rigid registrations with one point 1.5 m away.

python benchmarks/bench_outlier_memory.py [--points 3000]

A smooth curved sheet (the moving cloud) is bent by a known smooth field into the fixed cloud;
the moving cloud gets one point 1.5 m off on every axis. Each method runs in its own process
(peak RSS from ``ru_maxrss``), with and without the outlier; the error is the mean distance of
the moved sheet points (the outlier left out) from where the known field puts them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np
import pyvista as pv

METHODS = ("registration.nicp", "registration.cpd")


def clouds(n: int, outlier: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    u, v = rng.uniform(-1, 1, (2, n))
    sheet = np.column_stack([120 * u, 80 * v, 25 * (u**2 + v**2)])

    def bend(p: np.ndarray) -> np.ndarray:
        return p + np.column_stack(
            [4 * np.sin(p[:, 1] / 40), 3 * np.cos(p[:, 0] / 50), 5 * np.sin(p[:, 0] / 60)]
        )

    fixed = bend(sheet) + rng.normal(0, 0.3, sheet.shape)
    truth = bend(sheet)
    moving = np.vstack([sheet, [[1500.0, 1500.0, 1500.0]]]) if outlier else sheet
    return moving, fixed, truth


def one(method: str, n: int, outlier: bool) -> dict:
    from ribpath.registry import Registry

    moving, fixed, truth = clouds(n, outlier)
    reg = Registry()
    m = reg.method(method, stage="registration")
    params = reg.make_params(m, {}, "bench")
    t = time.perf_counter()
    out, _ = reg.run_method(
        m, {"moving": pv.PolyData(moving), "fixed": pv.PolyData(fixed)}, params, "bench"
    )
    seconds = time.perf_counter() - t
    moved = np.asarray(out["moved"].points)[:n]
    return {
        "error_mm": float(np.linalg.norm(moved - truth, axis=1).mean()),
        "seconds": seconds,
        "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=3000)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--outlier", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.points, bool(args.outlier))))
        return
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"{args.points} points, outlier at (1500, 1500, 1500) mm"
    )
    print("| method | outlier | error (mm) | seconds | peak RSS (MiB) |\n|---|---|---|---|---|")
    for method in METHODS:
        for outlier in (0, 1):
            cmd = [
                sys.executable,
                __file__,
                "--one",
                method,
                "--outlier",
                str(outlier),
                "--points",
                str(args.points),
            ]
            r = json.loads(
                subprocess.run(cmd, capture_output=True, text=True, check=True)
                .stdout.strip()
                .splitlines()[-1]
            )
            print(
                f"| {method} | {'yes' if outlier else 'no'} | {r['error_mm']:.2f} | "
                f"{r['seconds']:.1f} | {r['peak_mib']:.0f} |"
            )


if __name__ == "__main__":
    main()
