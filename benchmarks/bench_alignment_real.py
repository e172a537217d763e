"""The coarse alignment, and rigid ICP from it, on a real CT's cartilage: P_ct
(``ct.labelmap``) onto posed copies of itself that name only their sides, as a compounded
sweep does.

    ribpath run --template CT_DICOM --template-labels SEG.nii.gz --ct ct.labelmap -o out \
        --until ct_extraction
    python benchmarks/bench_alignment_real.py out/scene/cartilage_points.vtp [--poses 6]

Each pose: any yaw, up to 15 degrees of tilt about the other two axes, up to 100 mm away; half
the points kept, 0.5 mm noise. Printed: the mean distance of the aligned cartilage to its posed
copy (mm) per pose, after the alignment and after ``registration.icp`` started from it.
"""

from __future__ import annotations

import argparse

import numpy as np
import pyvista as pv
from scipy.spatial.transform import Rotation

from ribpath.registry import Registry
from ribpath.scene import label_names, labelled_points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cloud", help="P_ct of a real CT (.vtp with labels)")
    ap.add_argument("--poses", type=int, default=6)
    a = ap.parse_args()
    ct = pv.read(a.cloud)
    names, lab = label_names(ct), np.asarray(ct.point_data["label"])
    pts = np.asarray(ct.points, float)
    side = np.array(
        [{"L": 1, "R": 2}.get(names[v][:1], 3) if names[v][1:].isdigit() else 3 for v in lab]
    )
    registry = Registry(only={"ribpath_align", "ribpath_reg_icp"})
    method = registry.method("alignment.sternum-pca")
    params = registry.make_params(method, {}, "bench")
    icp = registry.method("registration.icp")
    icp_params = registry.make_params(icp, {}, "bench")
    print(f"{a.cloud}: {len(pts)} points, labels {sorted({names[v] for v in np.unique(lab)})}")
    errors, icp_errors = [], []
    for seed in range(a.poses):
        rng = np.random.default_rng(seed)
        tilt = rng.uniform(-15, 15, 2)
        turn = Rotation.from_euler("xyz", [*tilt, rng.uniform(-180, 180)], degrees=True)
        shift = rng.uniform(-100, 100, 3)
        keep = rng.random(len(pts)) < 0.5
        posed = turn.apply(pts[keep]) + shift + rng.normal(0, 0.5, (keep.sum(), 3))
        fixed = labelled_points(posed, side[keep], {1: "left", 2: "right", 3: "sternum"})
        truth = turn.apply(pts) + shift
        out, _ = registry.run_method(method, {"moving": ct, "fixed": fixed}, params, "bench")
        errors.append(float(np.linalg.norm(out["transform"].apply(pts) - truth, axis=1).mean()))
        inputs = {"moving": ct, "fixed": fixed, "initial": out["transform"]}
        reg, _ = registry.run_method(icp, inputs, icp_params, "bench")
        icp_errors.append(float(np.linalg.norm(reg["transform"].apply(pts) - truth, axis=1).mean()))
        print(f"pose {seed}: alignment {errors[-1]:.2f} mm, ICP {icp_errors[-1]:.2f} mm")
    for name, e in (("alignment", errors), ("ICP", icp_errors)):
        print(f"{name}: mean {np.mean(e):.2f} mm, max {np.max(e):.2f} mm over {a.poses} poses")


if __name__ == "__main__":
    main()
