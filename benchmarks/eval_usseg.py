"""CUS-Net on unseen simulated volunteers: the paper's Tables I and II and the VAE figures.

    python benchmarks/eval_usseg.py --test DIR [--weights DIR] [--json OUT.json]

DIR holds patient scenes never used for training (e.g. ``ribpath phantom patient --seed 2001
--frames 2400 -o DIR/p2001``, the same for 2002). Per subject the paper's protocol picks 50
background, 50 sternum, 50 rib, 50 transition and 500 cartilage frames.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ribpath_usseg.data import load_folder
from ribpath_usseg.evaluate import evaluate
from ribpath_usseg.weights import SHIPPED

PAPER_T1 = {
    "background": (1.0, 1.0, 1.0, 1.0),
    "sternum": (0.96, 0.48, 1.0, 0.96),
    "rib": (0.95, 0.35, 1.0, 0.96),
    "transition": (0.87, 0.67, 0.89, 0.89),
    "cartilage": (0.96, 0.97, 0.93, 0.98),
}
PAPER_T2 = {
    "coarse: U-Net": "0.53 / 0.43",
    "coarse: DeepLabV3+": "0.69 / 0.61",
    "fine (mixed classes)": "0.72 / 0.64",
    "fine cartilage": "0.88 / 0.79",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--test", required=True)
    ap.add_argument("--weights", default=str(SHIPPED))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json")
    a = ap.parse_args()
    frames = load_folder(a.test)
    t = time.perf_counter()
    m = evaluate(Path(a.weights), frames, a.seed)
    print(
        f"{m['subjects']} unseen subjects, frames {m['frames']} ({time.perf_counter() - t:.0f} s)"
    )
    print(
        "\n| class | accuracy | sensitivity | specificity | AUC | paper (acc / sens / spec / AUC) |"
    )
    print("|---|---|---|---|---|---|")
    for r in m["classification"]:
        p = " / ".join(f"{v:.2f}" for v in PAPER_T1[r["class"]])
        print(
            f"| {r['class']} | {r['accuracy']:.3f} | {r['sensitivity']:.3f} | "
            f"{r['specificity']:.3f} | {r['auc']:.3f} | {p} |"
        )
    print("\n| segmentation | frames | Dice | IoU | paper Dice / IoU |\n|---|---|---|---|---|")
    for r in m["segmentation"]:
        print(
            f"| {r['segmentation']} | {r['frames']} | {r['dice']:.3f} +- {r['dice_sd']:.3f} | "
            f"{r['iou']:.3f} +- {r['iou_sd']:.3f} | {PAPER_T2.get(r['segmentation'], '-')} |"
        )
    v = m["vae"]
    print(
        f"\nVAE on {v['frames']} decayed true cartilage masks: Dice {v['dice_decayed']:.3f} -> "
        f"{v['dice_after_vae']:.3f} after snap + fuse ({v['dice_snap_only']:.3f} for the "
        f"decoded shape alone; {100 * v['improved_share']:.0f} % of masks improved); on the "
        f"{100 * v['implausible_decayed_share']:.0f} % the chain snaps (implausible): "
        f"{v['dice_decayed_implausible']:.3f} -> {v['dice_after_vae_implausible']:.3f}; "
        f"snapped in the chain: {m['vae_snapped_in_chain']} frames"
    )
    if a.json:
        Path(a.json).write_text(json.dumps(m, indent=1) + "\n")


if __name__ == "__main__":
    main()
