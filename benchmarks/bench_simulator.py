"""Simulated B-mode against the real cartilage frame, in numbers, and a side-by-side picture.

python benchmarks/bench_simulator.py [--seeds 1-6] [--frames 16] [--picture FILE]

Cartilage frames of phantom sweeps (each sweep its own random settings, as the training data
has them) and the real frame are measured the same way (``ribpath_phantom.realism``); the real
frame's regions come from the paper's own mask for it. The real frame is only measured here.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import realframe
from PIL import Image

from ribpath_phantom.anatomy import body_to_robot
from ribpath_phantom.bmode import CLASSES, Settings, bmode, label_frames, masks_and_classes
from ribpath_phantom.method import make_anatomy
from ribpath_phantom.realism import regions_from_annotation, regions_from_labels, statistics
from ribpath_phantom.scan import Probe, acquire

FIGURES = {
    "speckle_axial_mm": "speckle grain, axial (mm, autocovariance FWHM)",
    "speckle_lateral_mm": "speckle grain, lateral (mm)",
    "soft_mean": "soft tissue mean grey level",
    "soft_sd": "soft tissue grey-level SD",
    "cartilage_contrast_db": "cartilage to soft tissue (dB)",
    "pleura_db": "pleural line to soft tissue (dB)",
    "lung_db": "under the pleura to soft tissue (dB)",
}


def seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def simulated(seed: int, frames: int) -> tuple[list[dict], list[np.ndarray], list[dict]]:
    """Figures of ``frames`` cartilage frames of one sweep (settings drawn from ``seed``)."""
    anatomy, probe = make_anatomy(seed), Probe()
    rng = np.random.default_rng(seed)
    acq = acquire(anatomy, body_to_robot(rng, 15, 15), probe, 600, rng, 1.0, 0.0, 0.0, 0.0)
    labels = label_frames(anatomy, probe, acq.image_to_body)
    _, cls = masks_and_classes(labels, probe)
    pick = np.flatnonzero(cls == CLASSES.index("cartilage"))
    pick = pick[np.linspace(0, len(pick) - 1, min(frames, len(pick))).astype(int)]
    settings = Settings.sample(rng)
    images = bmode(labels[pick], probe, settings, rng)
    wide = np.repeat(labels[pick], probe.width_px // probe.scanlines, axis=2)
    stats = [
        statistics(im, regions_from_labels(lab, probe.spacing), probe.spacing)
        for im, lab in zip(images, wide, strict=True)
    ]
    return stats, list(images[:1]), [settings.record()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-6")
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--picture", type=Path)
    args = ap.parse_args()
    img, spacing = realframe.frame()
    ys, xs = realframe.content(img)
    real_img, real_mask = img[ys, xs], realframe.paper_mask(img.shape)[ys, xs]
    real = statistics(real_img, regions_from_annotation(real_img, real_mask, spacing), spacing)
    t0 = time.perf_counter()
    rows, examples = [], []
    for s in seeds(args.seeds):
        stats, ims, _ = simulated(s, args.frames)
        rows += stats
        examples += ims
    elapsed = time.perf_counter() - t0
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"{len(rows)} simulated cartilage frames from seeds {args.seeds} in {elapsed:.0f} s"
    )
    print("| figure | real frame | simulated median | simulated 5-95 % | median / real |")
    print("|---|---|---|---|---|")
    for key, name in FIGURES.items():
        v = np.array([r[key] for r in rows if np.isfinite(r[key])])
        med, lo, hi = np.median(v), np.percentile(v, 5), np.percentile(v, 95)
        print(
            f"| {name} | {real[key]:.2f} | {med:.2f} | {lo:.2f} to {hi:.2f} | "
            f"{med / real[key]:.2f} |"
        )
    if args.picture:
        h = real_img.shape[0]
        sims = [
            np.asarray(Image.fromarray(e).resize((round(e.shape[1] * h / e.shape[0]), h)))
            for e in examples[:2]
        ]
        gap = np.full((h, 8), 255, np.uint8)
        Image.fromarray(
            np.concatenate([real_img, gap, *[x for s in sims for x in (s, gap)]][:-1], 1)
        ).save(args.picture)
        print(f"wrote {args.picture}")


if __name__ == "__main__":
    main()
