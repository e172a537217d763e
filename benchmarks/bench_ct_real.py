"""Both CT-extraction methods on the real CT in ``../shared/data/real/ct`` (a DICOM series and
TotalSegmentator's label map of it): the share of P_ct within 3 mm of TotalSegmentator's
costal_cartilages, the share of that label's front surface within 3 mm of P_ct, points in the
liver, branches and seconds.

python benchmarks/bench_ct_real.py [--data ../shared/data/real/ct]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import SimpleITK as sitk

from ribpath.inputs import read_ct, read_labelmap
from ribpath.registry import Registry
from ribpath.scene import attach_label_names, label_names
from ribpath_ct.reference import score_cloud

CARTILAGE, LIVER = "costal_cartilages", "liver"


def main() -> None:
    here = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=here.parent / "shared" / "data" / "real" / "ct")
    args = ap.parse_args()
    ct = read_ct(args.data / "example_ct_dicom")
    seg_path = args.data / "example_seg_dicom.nii.gz"
    seg, names = read_labelmap(seg_path)
    value = {n: v for v, n in names.items()}
    reference = sitk.ReadImage(str(seg_path))
    reg = Registry(only={"ribpath_ct"})
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"CT {'x'.join(map(str, ct.GetSize()))} at "
        f"{' x '.join(f'{s:.2f}' for s in ct.GetSpacing())} mm"
    )
    print(
        "| method | on cartilage (<= 3 mm) | front covered (<= 3 mm) | points in liver "
        "| points | branches | numbering | seconds |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for method_id in ("ct.threshold", "ct.labelmap"):
        method = reg.method(method_id)
        inputs = {"ct": ct, "segmentation": attach_label_names(seg, names)}
        t = time.perf_counter()
        out, _ = reg.run_method(method, inputs, reg.make_params(method, {}, "bench"), "bench")
        seconds = time.perf_counter() - t
        cloud = out["cartilage_points"]
        s = score_cloud(cloud, reference, [value[CARTILAGE]], [value[LIVER]])
        branches = ",".join(n for n in label_names(cloud).values() if n != "sternum")
        print(
            f"| {method_id} | {s['on_cartilage']:.1%} | {s['front_covered']:.1%} | "
            f"{s['in_organs']:.0f} | {s['points']:.0f} | {branches} | "
            f"{out['diagnostics']['numbering']} | {seconds:.1f} |"
        )


if __name__ == "__main__":
    main()
