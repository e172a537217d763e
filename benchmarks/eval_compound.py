"""P_us against the patient's true cartilage surface, from true masks and from CUS-Net's.

    python benchmarks/eval_compound.py --seeds 2001 2002 [--frames 2400] [--scenes DIR ...]

For each simulated patient (or scene given), segments the sweep with ``usseg.ground-truth`` and
``usseg.cusnet`` (shipped weights unless ``--weights``), compounds with ``compounding.pnn``'s
defaults without ``transition_ends`` (the cartilage ends transition frames show) and with it, and
prints Chamfer, coverage, how far out along its cartilages P_us reaches (the least share of a
cartilage's length), how much of a cartilage's sternal end it misses (the largest share) and
what DBSCAN removed, as a markdown table; then, per segmentation, what
its masks call the true cartilage pixels of the frames truly classed transition.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import Scene, Sweep
from ribpath_compound import CompoundParams
from ribpath_compound.method import run_compound
from ribpath_usseg import CusNetParams, GroundTruthParams
from ribpath_usseg.method import run_cusnet, run_ground_truth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="*", default=[2001, 2002])
    ap.add_argument("--frames", type=int, default=2400)
    ap.add_argument("--scenes", nargs="*", default=[])
    ap.add_argument("--weights", default="")
    a = ap.parse_args()
    reg = Registry(only=["ribpath_phantom"])
    scenes = [(p, Scene.load(p)) for p in a.scenes] or [
        (f"seed {s}", run_source(reg, "phantom.patient", {"seed": s, "frames": a.frames}, "b"))
        for s in a.seeds
    ]
    print(
        "| patient | masks | transition ends | Chamfer (mm) | P_us->truth | truth->P_us | coverage "
        "| lateral reach | sternal gap | beyond 2-5 | outlier clusters (points) | seconds |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    calls = []
    for name, scene in scenes:
        inputs = {
            "sweep": scene.get("sweep").data,
            "gt_masks": scene.get("gt_sweep_masks").data,
            "gt_classes": scene.get("gt_sweep_classes").data,
        }
        for label in ("ground truth", "usseg.cusnet"):
            if label == "ground truth":
                out = run_ground_truth(inputs, GroundTruthParams())
            else:
                out = run_cusnet(inputs, CusNetParams(weights=a.weights))
            calls.append((name, label, transition_calls(out["masks"], inputs)))
            for ends in (False, True):
                t = time.perf_counter()
                res = run_compound(
                    {
                        "sweep": inputs["sweep"],
                        "masks": out["masks"],
                        "classes": out["classes"],
                        "gt_surface": scene.get("gt_cartilage_surface").data,
                    },
                    CompoundParams(transition_ends=ends),
                )
                dt = time.perf_counter() - t
                m, d = res["metrics"], res["diagnostics"]
                print(
                    f"| {name} | {label} | {'yes' if ends else 'no'} | {m['chamfer_mm']:.3f} | "
                    f"{m['pus_to_truth_mm']:.3f} | {m['truth_to_pus_mm']:.3f} | "
                    f"{100 * m['coverage']:.1f} % | {100 * m['lateral_reach']:.1f} % | "
                    f"{100 * m['sternal_gap']:.1f} % | "
                    f"{100 * m['pus_beyond_truth_share']:.1f} % | {d['outlier_clusters']} "
                    f"({d['outlier_points']}) | {dt:.1f} |"
                )

    print(
        "\nWhat each segmentation calls the true cartilage pixels of the true transition frames:\n"
    )
    print("| patient | masks | " + " | ".join(VALUES) + " |")
    print("|---|---|" + "---|" * len(VALUES))
    for name, label, share in calls:
        print(
            f"| {name} | {label} | " + " | ".join(f"{100 * share[v]:.1f} %" for v in VALUES) + " |"
        )


VALUES = {"cartilage": 1, "rib": 2, "sternum": 3, "bone of unknown type": 4, "nothing": 0}


def transition_calls(masks: Sweep, inputs: dict) -> dict[str, float]:
    """Share of the true cartilage pixels of the truly transition frames per value the masks
    give them."""
    truth = inputs["gt_masks"].frames
    frames = np.array(inputs["gt_classes"]["frame_class"]) == "transition"
    true = truth[frames] == VALUES["cartilage"]
    got = masks.frames[frames][true]
    return {k: float((got == v).mean()) if got.size else 0.0 for k, v in VALUES.items()}


if __name__ == "__main__":
    main()
