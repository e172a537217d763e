"""CUS-Net on the real cartilage frame: its class, and Dice against the paper's own mask.

python benchmarks/bench_real_frame.py [--weights DIR] [--picture docs/images/usseg-real.png]

The frame is 35 mm deep (0.092 mm per pixel). It is a check only: no network, checkpoint or
parameter is chosen on it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import realframe
from PIL import Image

from ribpath_usseg.cusnet import CusNet
from ribpath_usseg.data import CLASSES


def dice(a: np.ndarray, b: np.ndarray) -> float:
    return float(2 * (a & b).sum() / max(a.sum() + b.sum(), 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="")
    ap.add_argument("--picture", type=Path)
    args = ap.parse_args()
    img, spacing = realframe.frame()
    truth = realframe.paper_mask(img.shape)
    net = CusNet(args.weights or None)
    t = time.perf_counter()
    seg = net.segment(img[None], spacing=spacing, keep=True)
    ms = 1000 * (time.perf_counter() - t)
    mask = seg.masks[0] == 1
    probs = dict(zip(CLASSES, seg.probabilities[0].round(3).tolist(), strict=True))
    print(f"class {CLASSES[int(seg.classes[0])]}, probabilities {probs}")
    print(
        f"Dice against the paper's mask {dice(mask, truth):.3f} "
        f"(before the VAE {dice(seg.fine[0], truth):.3f}); {mask.sum()} px; {ms:.0f} ms"
    )
    if args.picture:
        rgb = np.repeat(img[..., None], 3, axis=2).astype(float)
        overlay = rgb.copy()
        overlay[mask] = overlay[mask] * 0.5 + np.array([0, 200, 80]) * 0.5
        edge = truth ^ np.roll(truth, 1, 0) | truth ^ np.roll(truth, 1, 1)
        overlay[edge] = [255, 60, 60]
        Image.fromarray(np.concatenate([rgb, overlay], 1).astype(np.uint8)).save(args.picture)
        print(f"wrote {args.picture}")


if __name__ == "__main__":
    main()
