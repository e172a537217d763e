"""registration.icp vs open3d's ICP called directly, same input, same machine, one run.

    python benchmarks/bench_icp.py [--repeats 5]

Input: probreg's face-x -> face-y (23,728 corresponding points), ../shared/data/peers/.
Prints wall time of each (median of repeats), their ratio, and the mean correspondence error.
open3d is called as the plugin calls it: the fixed cloud fitted onto the moving one, the fit
inverted (a sweep sees part of what the template shows).
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pyvista as pv

from ribpath.registry import Registry

PEERS = Path(__file__).resolve().parents[2] / "shared" / "data" / "peers"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    x = np.loadtxt(PEERS / "probreg-face-x.txt")
    y = np.loadtxt(PEERS / "probreg-face-y.txt")
    reg = Registry(only={"ribpath_reg_icp"}, exclude=set())
    method = reg.method("registration.icp")
    params = method.params()
    r = o3d.pipelines.registration

    def ours() -> np.ndarray:
        out, _ = reg.run_method(
            method, {"moving": pv.PolyData(x), "fixed": pv.PolyData(y)}, params, "bench"
        )
        return out["moved"].points

    def peer() -> np.ndarray:
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(y))
        dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x))
        res = r.registration_icp(
            src,
            dst,
            params.max_correspondence_mm,
            np.eye(4),
            r.TransformationEstimationPointToPoint(),
            r.ICPConvergenceCriteria(1e-9, params.relative_rmse, params.max_iterations),
        )
        moving = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x))
        return np.asarray(moving.transform(np.linalg.inv(res.transformation)).points)

    rows = {}
    for name, fn in (("ribpath registration.icp", ours), ("open3d registration_icp", peer)):
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            moved = fn()
            times.append(time.perf_counter() - t)
        err = float(np.linalg.norm(moved - y, axis=1).mean())
        rows[name] = (float(np.median(times)), err)
    print(
        f"machine: {platform.machine()} {platform.processor() or ''}, "
        f"{o3d.__version__=}, repeats={args.repeats}"
    )
    for name, (sec, err) in rows.items():
        print(f"{name:28s} {sec * 1000:8.1f} ms   mean correspondence error {err:.3f} mm")
    (a, _), (b, _) = rows.values()
    print(f"time ratio ribpath / open3d: {a / b:.2f}")


if __name__ == "__main__":
    main()
