"""CUS-Net speed per frame and per module on this CPU, beside the paper's GPU figures.

    python benchmarks/bench_usseg.py [--threads 2] [--frames 256]

Frames from an unseen simulated sweep (seed 2001); the shipped ``lite`` weights unless
``--weights``. Each module is timed alone at batch 1 (the robot's frame-by-frame case) and the
whole chain at batch 1 and batch 32; the VAE snap (encode, KD-tree query over the bank,
decode) on one mask at a time.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import torch

from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath_usseg.cusnet import CusNet
from ribpath_usseg.data import CARTILAGE, class_indices, to_input, to_target

PAPER_MS = {"coarse": 27, "classification": 9, "cam": 90, "fine": 59, "vae": 756}


def per_call(fn, repeats: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return 1000 * (time.perf_counter() - t) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=256)
    ap.add_argument("--weights", default="")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    scene = run_source(
        Registry(only={"ribpath_phantom"}), "phantom.patient", {"seed": 2001, "frames": a.frames}
    )
    frames = scene.get("sweep").data.frames
    cls = class_indices(scene.get("gt_sweep_classes").data, "bench")
    net = CusNet(a.weights or None)
    cfg = net.cfg
    x = to_input(frames[:1], cfg.width, cfg.height)
    size = (cfg.height, cfg.width)
    with torch.no_grad():
        c = net.coarse(x)
        m = (c > 0).float()
        logits, feats = net.classifier(torch.cat([x, m], 1))
        cam = net.classifier.cam(feats, logits.argmax(1), size)
        fine_in = torch.cat([x, cam], 1)
        ms = {
            "coarse": per_call(lambda: net.coarse(x), 30),
            "classification": per_call(lambda: net.classifier(torch.cat([x, m], 1)), 30),
            "cam": per_call(lambda: net.classifier.cam(feats, logits.argmax(1), size), 30),
            "fine": per_call(lambda: net.fine["fine_cartilage"](fine_in, feats), 30),
        }
    masks = scene.get("gt_sweep_masks").data.frames[cls == CARTILAGE][:20] == 1
    small = to_target(masks, cfg.vae_width, cfg.vae_height)
    ms["vae"] = np.mean(
        [per_call(lambda i=i: net.snapper(small[i : i + 1]), 5) for i in range(len(small))]
    )
    one = per_call(lambda: net.segment(frames[:1], batch=1), 20)
    t = time.perf_counter()
    net.segment(frames, batch=32)
    batched = 1000 * (time.perf_counter() - t) / len(frames)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}, {a.threads} threads; config {cfg.name}, "
        f"bank {len(net.snapper.bank)} latents"
    )
    print("\n| module | ribpath CPU (ms / frame) | paper GPU (ms / frame) |\n|---|---|---|")
    for k, v in ms.items():
        print(f"| {k} | {v:.2f} | {PAPER_MS[k]} |")
    print(f"| whole chain, batch 1 | {one:.1f} | {sum(PAPER_MS.values())} |")
    print(f"| whole chain, batch 32 | {batched:.1f} | - |")


if __name__ == "__main__":
    main()
