"""The coarse alignment, and registrations from it, on a real CT's cartilage: P_ct
(``ct.labelmap``) onto posed copies of itself that name only their sides, as a compounded
sweep does.

    ribpath run --template CT_DICOM --template-labels SEG.nii.gz --ct ct.labelmap -o out \
        --until ct_extraction
    python benchmarks/bench_alignment_real.py out/scene/cartilage_points.vtp [--poses 6] \
        [--methods registration.icp,registration.cpd]

Each pose: any yaw, up to 15 degrees of tilt about the other two axes, up to 100 mm away; half
the points kept, 0.5 mm noise. Printed: the mean distance of the aligned cartilage to its posed
copy (mm) per pose, after the alignment and after each of ``--methods`` started from it, and
each method's seconds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pyvista as pv
from scipy.spatial.transform import Rotation

from ribpath.registry import Registry
from ribpath.scene import label_names, labelled_points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cloud", help="P_ct of a real CT (.vtp with labels)")
    ap.add_argument("--poses", type=int, default=6)
    ap.add_argument("--methods", default="registration.icp", help="comma-separated")
    a = ap.parse_args()
    ct = pv.read(a.cloud)
    names, lab = label_names(ct), np.asarray(ct.point_data["label"])
    pts = np.asarray(ct.points, float)
    side = np.array(
        [{"L": 1, "R": 2}.get(names[v][:1], 3) if names[v][1:].isdigit() else 3 for v in lab]
    )
    registry = Registry()
    method = registry.method("alignment.sternum-pca")
    params = registry.make_params(method, {}, "bench")
    methods = {m: registry.method(m) for m in a.methods.split(",") if m}
    method_params = {m: registry.make_params(r, {}, "bench") for m, r in methods.items()}
    print(f"{a.cloud}: {len(pts)} points, labels {sorted({names[v] for v in np.unique(lab)})}")
    errors: dict[str, list[float]] = {"alignment": [], **{m: [] for m in methods}}
    seconds: dict[str, list[float]] = {m: [] for m in methods}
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
        errors["alignment"].append(
            float(np.linalg.norm(out["transform"].apply(pts) - truth, axis=1).mean())
        )
        for name, m in methods.items():
            inputs = {"moving": ct, "fixed": fixed, "initial": out["transform"]}
            start = time.perf_counter()
            reg, _ = registry.run_method(m, inputs, method_params[name], "bench")
            seconds[name].append(time.perf_counter() - start)
            moved = reg["transform"].apply(pts)
            errors[name].append(float(np.linalg.norm(moved - truth, axis=1).mean()))
        line = ", ".join(f"{n} {e[-1]:.2f} mm" for n, e in errors.items())
        print(f"pose {seed}: {line}")
    for name, e in errors.items():
        took = f", {np.median(seconds[name]):.1f} s" if name in seconds else ""
        spread = f"mean {np.mean(e):.2f} mm, max {np.max(e):.2f} mm"
        print(f"{name}: {spread} over {a.poses} poses{took}")


if __name__ == "__main__":
    main()
