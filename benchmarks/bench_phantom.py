"""Time to generate a phantom template (anatomy, CT, ground truth, files), per sub-step, and the
CT's median HU per structure (docs/phantom.md, "CT values").

python benchmarks/bench_phantom.py [--spacing 1.0] [--seed 1]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np
import SimpleITK as sitk

from ribpath.scene import Node, Scene
from ribpath_phantom.anatomy import label_names
from ribpath_phantom.ct import render_ct
from ribpath_phantom.method import make_anatomy
from ribpath_phantom.truth import cartilage_surface, waypoints


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spacing", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    times = {}
    t0 = time.perf_counter()
    anatomy = make_anatomy(args.seed)
    times["anatomy (tubes, organs)"] = time.perf_counter() - t0
    t = time.perf_counter()
    ct, labels = render_ct(anatomy, (args.spacing,) * 3, np.random.default_rng(args.seed))
    times["CT + labelmap"] = time.perf_counter() - t
    t = time.perf_counter()
    surface, path = cartilage_surface(anatomy, np.eye(4)), waypoints(anatomy, np.eye(4))
    times["surfaces + waypoints"] = time.perf_counter() - t
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        Scene(
            [
                Node("ct", "image", ct, "template"),
                Node("gt_labels", "labelmap", labels, "template", {"labels": label_names()}),
                Node("gt_cartilage_surface", "points", surface, "template"),
                Node("gt_waypoints", "path", path, "template"),
            ]
        ).save(os.path.join(tmp, "s"))
    times["write scene (NIfTI gz, vtp)"] = time.perf_counter() - t
    total = time.perf_counter() - t0
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"CT {ct.GetSize()} at {args.spacing} mm"
    )
    print("| step | seconds |\n|---|---|")
    for k, v in times.items():
        print(f"| {k} | {v:.2f} |")
    print(f"| **total** | **{total:.2f}** |")
    hu, lab = sitk.GetArrayFromImage(ct), sitk.GetArrayFromImage(labels)
    names = label_names()
    groups = {
        "cartilage": [k for k, n in names.items() if n.startswith("cartilage_")],
        "ribs": [k for k, n in names.items() if n.startswith("rib_")],
        "sternum": [k for k, n in names.items() if n == "sternum"],
        "muscle": [k for k, n in names.items() if n == "muscle"],
    }
    print(
        "median HU: "
        + ", ".join(f"{g} {np.median(hu[np.isin(lab, ks)]):.0f}" for g, ks in groups.items())
    )


if __name__ == "__main__":
    main()
