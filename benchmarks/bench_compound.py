"""Compounding speed: frames per second into a 0.5 mm grid, and peak memory.

    python benchmarks/bench_compound.py --frames 3000 [--scene DIR]

Reconstructs a simulated sweep (``ribpath phantom patient``, or the scene given) with
``compounding.pnn``'s reconstruction (PNN, mean, hole filling) and, beside it, a
straightforward numpy implementation of the same PNN mean (``np.add.at`` per pixel) on the
first 300 frames. Peak memory is the process's maximum resident set, before and after.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import Scene
from ribpath_compound.reconstruct import reconstruct


def numpy_pnn(images, cart, use, poses, spacing, voxel):
    """PNN MEAN the plain way: every pixel to world, np.add.at into the grid."""
    h, w = images.shape[1:]
    rows, cols = np.mgrid[:h, :w]
    local = np.stack([cols.ravel() * spacing[0], rows.ravel() * spacing[1], np.zeros(h * w)], 1)
    world = np.einsum("nij,pj->npi", poses[:, :3, :3], local) + poses[:, None, :3, 3]
    lo = world.reshape(-1, 3).min(0) - 1
    idx = np.rint((world.reshape(-1, 3) - lo) / voxel).astype(np.int64)
    dims = idx.max(0) + 1
    flat = (idx[:, 2] * dims[1] + idx[:, 1]) * dims[0] + idx[:, 0]
    total = np.zeros(int(np.prod(dims)))
    count = np.zeros(int(np.prod(dims)))
    np.add.at(total, flat, images.reshape(-1).astype(float))
    np.add.at(count, flat, 1.0)
    keep = use[:, None].repeat(h * w, 1).ravel()
    cart_total = np.zeros(int(np.prod(dims)))
    np.add.at(cart_total, flat[keep], cart.reshape(-1)[keep].astype(float))
    return total / np.maximum(count, 1)


def rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--scene", help="a patient scene with sweep and gt_sweep_masks")
    ap.add_argument("--voxel", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    if a.scene:
        scene = Scene.load(a.scene)
    else:
        reg = Registry(only=["ribpath_phantom"])
        scene = run_source(reg, "phantom.patient", {"seed": a.seed, "frames": a.frames}, "bench")
    sweep, masks = scene.get("sweep").data, scene.get("gt_sweep_masks").data
    names = scene.get("gt_sweep_classes").data["frame_class"]
    use = np.array([c == "cartilage" for c in names])
    cart = masks.frames == 1
    n = sweep.n_frames
    print(f"{n} frames of {sweep.frames.shape[2]} x {sweep.frames.shape[1]} px, {a.voxel} mm grid")
    before = rss_mib()
    times = []
    for _ in range(a.repeats):
        t = time.perf_counter()
        vol = reconstruct(sweep.frames, cart, use, sweep.image_to_reference, sweep.spacing, a.voxel)
        times.append(time.perf_counter() - t)
    best = min(times)
    print(
        f"ribpath: {n / best:.0f} frames/s (best of {a.repeats}: {best:.2f} s), grid "
        f"{vol.shape[::-1]}, peak RSS {rss_mib():.0f} MiB (data loaded: {before:.0f} MiB)"
    )
    k = min(300, n)
    t = time.perf_counter()
    numpy_pnn(
        sweep.frames[:k], cart[:k], use[:k], sweep.image_to_reference[:k], sweep.spacing, a.voxel
    )
    slow = time.perf_counter() - t
    t = time.perf_counter()
    reconstruct(
        sweep.frames[:k],
        cart[:k],
        use[:k],
        sweep.image_to_reference[:k],
        sweep.spacing,
        a.voxel,
        fill_mm=0,
    )
    fast = time.perf_counter() - t
    print(
        f"numpy np.add.at PNN, {k} frames: {k / slow:.0f} frames/s; ribpath without hole "
        f"filling, same frames: {k / fast:.0f} frames/s ({slow / fast:.1f}x)"
    )


if __name__ == "__main__":
    main()
