"""Time to simulate a robotic sweep (poses, labels in the planes, B-mode, masks), per step.

python benchmarks/bench_sweep.py [--frames 3000] [--seed 2] [--against CHECKOUT]

``--against`` runs the same benchmark, right after, on another checkout of ribpath (e.g. a
``git worktree`` of the previous simulator), so the two are timed in one run.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time

import numpy as np

from ribpath_phantom.anatomy import body_to_robot
from ribpath_phantom.bmode import Settings, bmode, label_frames, masks_and_classes
from ribpath_phantom.method import make_anatomy
from ribpath_phantom.scan import Probe, acquire
from ribpath_phantom.sweep import BATCH


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--against", help="another ribpath checkout to time the same way")
    args = ap.parse_args()
    anatomy, probe = make_anatomy(args.seed), Probe()
    rng = np.random.default_rng(args.seed)
    pose = body_to_robot(rng, 15, 15)
    t0 = time.perf_counter()
    acq = acquire(anatomy, pose, probe, args.frames, rng, 1.0, 0.0, 0.2, 0.1)
    times = {"plan + poses": time.perf_counter() - t0, "labels": 0.0, "B-mode": 0.0, "masks": 0.0}
    settings = Settings.sample(rng)
    for start in range(0, len(acq.timestamps), BATCH):
        t = time.perf_counter()
        labels = label_frames(anatomy, probe, acq.image_to_body[start : start + BATCH])
        times["labels"] += time.perf_counter() - t
        t = time.perf_counter()
        bmode(labels, probe, settings, rng)
        times["B-mode"] += time.perf_counter() - t
        t = time.perf_counter()
        masks_and_classes(labels, probe)
        times["masks"] += time.perf_counter() - t
    total = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"{args.frames} frames of {probe.width_px} x {probe.height_px}, "
        f"speed {acq.speed_mm_s:.1f} mm/s"
    )
    print("| step | seconds |\n|---|---|")
    for k, v in times.items():
        print(f"| {k} | {v:.1f} |")
    print(
        f"| **total** | **{total:.1f}** ({args.frames / total:.0f} frames/s), "
        f"peak RSS {peak:.0f} MiB |"
    )
    if args.against:
        import subprocess
        import sys
        from pathlib import Path

        other = Path(args.against).resolve()
        env = {**os.environ, "PYTHONPATH": f"{other / 'platform'}:{other / 'plugins'}"}
        cmd = [sys.executable, str(other / "benchmarks" / "bench_sweep.py")]
        cmd += ["--frames", str(args.frames), "--seed", str(args.seed)]
        print(f"\n{other}:")
        print(subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout)


if __name__ == "__main__":
    main()
