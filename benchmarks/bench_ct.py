"""ct.threshold on phantom templates the method was not tuned on: accuracy and time per step.

python benchmarks/bench_ct.py --seeds 101-110 [--spacing 1.0] [--set PARAM=VALUE ...]
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np

from ribpath.pipeline import parse_sets, run_source
from ribpath.registry import Registry
from ribpath.scene import attach_label_names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="101-110")
    ap.add_argument("--spacing", type=float, default=1.0)
    ap.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE")
    args = ap.parse_args()
    a, _, b = args.seeds.partition("-")
    seeds = range(int(a), int(b or a) + 1)
    reg = Registry(only={"ribpath_phantom", "ribpath_ct"})
    method = reg.method("ct.threshold")
    params = reg.make_params(method, parse_sets(args.set), "bench")
    rows = []
    for seed in seeds:
        scene = run_source(reg, "phantom.template", {"seed": seed, "spacing_mm": args.spacing})
        gt = scene.get("gt_labels")
        inputs = {
            "ct": scene.get("ct").data,
            "gt_labels": attach_label_names(gt.data, gt.meta["labels"]),
            "gt_cartilage_surface": scene.get("gt_cartilage_surface").data,
        }
        out, seconds = reg.run_method(method, inputs, params, "bench")
        m, d = out["metrics"], out["diagnostics"]
        rows.append(
            (
                seed,
                m["cartilages_found"],
                m["dice_cartilage"],
                m["branch_labels_correct"],
                m.get("chamfer_mm", np.nan),
                seconds,
                d,
            )
        )
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"phantom templates at {args.spacing} mm, seeds {args.seeds}"
    )
    print("| seed | found | Dice 2-5 | labels correct | Chamfer (mm) | seconds |")
    print("|---|---|---|---|---|---|")
    for seed, f, dice, lab, ch, sec, _ in rows:
        print(f"| {seed} | {f:.0f}/8 | {dice:.3f} | {lab:.0%} | {ch:.2f} | {sec:.1f} |")
    arr = np.array([r[1:6] for r in rows], float)
    print(
        f"| **mean** | {arr[:, 0].mean():.1f} | {arr[:, 1].mean():.3f} (min {arr[:, 1].min():.3f})"
        f" | {arr[:, 2].mean():.0%} | {arr[:, 3].mean():.2f} (max {arr[:, 3].max():.2f}) |"
        f" {arr[:, 4].mean():.1f} |"
    )
    steps = [k for k in rows[0][6] if k.endswith("_s")]
    print(
        "\nmean seconds per step: "
        + ", ".join(f"{k[:-2]} {np.mean([r[6][k] for r in rows]):.2f}" for k in steps)
    )


if __name__ == "__main__":
    main()
