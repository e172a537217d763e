"""Non-rigid CPD: registration.cpd vs pycpd and probreg, same input, same machine, one run.

    python benchmarks/bench_cpd.py [--points 1500] [--large 30000] [--repeats 3] [--set P=V ...]

Input: probreg's face-x -> face-y (23,728 points, rows correspond), ../shared/data/peers/.
The peers run with their default parameters on a common subsample of ``--points`` rows (at the
full 23,728 points pycpd needs an M x N matrix per step, several GB, and hours); ribpath runs on
the same subsample and on the full clouds, where it fits every point. Two more rows fit
subsamples only and move every row by the fitted field: 2,000 evenly spread points of each
cloud (a subsampled fit of the same clouds), and two random 2,000-row subsamples whose rows
differ, as two scans' would. Errors: ``row``, the mean distance of each moved point to its
corresponding fixed point; ``surface``, the mean distance of each moved point to the nearest
point of the whole fixed cloud. The subsample rows are timed ``--repeats`` times each, in turn,
and give the median (the first call of each also loads its code). ``--large`` also times
ribpath at that many points per cloud. ``--set`` changes a ``registration.cpd`` parameter for
every ribpath row (the peers keep their defaults).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np
import pyvista as pv
from scipy.spatial import cKDTree

from ribpath.pipeline import parse_sets
from ribpath.registry import Registry
from ribpath_reg_cpd import CpdParams
from ribpath_reg_cpd.cpd import cpd_nonrigid, farthest_subsample

CPD_ARGS = ("beta", "lam", "w", "max_iterations", "tolerance", "max_points", "rank")

PEERS = Path(__file__).resolve().parents[2] / "shared" / "data" / "peers"


def ours(reg: Registry, x: np.ndarray, y: np.ndarray, **values) -> tuple[np.ndarray, float]:
    method = reg.method("registration.cpd")
    params = reg.make_params(method, values, "bench")
    out, seconds = reg.run_method(
        method, {"moving": pv.PolyData(x), "fixed": pv.PolyData(y)}, params, "bench"
    )
    return np.asarray(out["moved"].points), seconds


def pycpd_run(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    from pycpd import DeformableRegistration

    t = time.perf_counter()
    moved, _ = DeformableRegistration(X=y, Y=x).register()
    return moved, time.perf_counter() - t


def probreg_run(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    from probreg import cpd

    t = time.perf_counter()
    result = cpd.registration_cpd(x, y, tf_type_name="nonrigid")
    moved = result.transformation.transform(x)
    return np.asarray(moved), time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1500)
    ap.add_argument("--large", type=int, default=30000)
    ap.add_argument("--repeats", type=int, default=3, help="timed runs on the subsample")
    ap.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE")
    args = ap.parse_args()
    sets = parse_sets(args.set)
    x = np.loadtxt(PEERS / "probreg-face-x.txt")
    y = np.loadtxt(PEERS / "probreg-face-y.txt")
    rows = np.random.default_rng(0).choice(len(x), args.points, replace=False)
    xs, ys = x[rows], y[rows]
    reg = Registry(only={"ribpath_reg_cpd"})
    fixed = cKDTree(y)

    def err(moved: np.ndarray, target: np.ndarray) -> tuple[float, float]:
        row = float(np.linalg.norm(moved - target, axis=1).mean())
        return row, float(fixed.query(moved, workers=-1)[0].mean())

    chosen = CpdParams(**sets)
    params = {k: getattr(chosen, k) for k in CPD_ARGS}

    def subsampled(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
        t = time.perf_counter()
        fit = cpd_nonrigid(x[a], y[b], **params)
        return fit(x), time.perf_counter() - t

    n = len(x)
    peers = {
        "ribpath registration.cpd": lambda: ours(reg, xs, ys, **sets),
        "pycpd 2.0 DeformableRegistration": lambda: pycpd_run(xs, ys),
        "probreg 0.3.8 registration_cpd nonrigid": lambda: probreg_run(xs, ys),
    }
    times: dict[str, list[float]] = {name: [] for name in peers}
    moved_by: dict[str, np.ndarray] = {}
    for _ in range(max(args.repeats, 1)):  # in turn: a slow spell of the machine hits all alike
        for name, run in peers.items():
            moved_by[name], sec = run()
            times[name].append(sec)
    results = [
        (name, args.points, *err(moved_by[name], ys), float(np.median(times[name])))
        for name in peers
    ]
    moved, sec = ours(reg, x, y, **sets)
    results.append(("ribpath registration.cpd, every point", n, *err(moved, y), sec))
    spread = params["max_points"]
    moved, sec = subsampled(farthest_subsample(x, spread), farthest_subsample(y, spread))
    results.append((f"ribpath CPD fitted on {spread:,} spread points", n, *err(moved, y), sec))
    rng = np.random.default_rng(1)
    moved, sec = subsampled(rng.choice(n, 2000, replace=False), rng.choice(n, 2000, replace=False))
    results.append(("ribpath CPD on 2,000 + 2,000 rows that differ", n, *err(moved, y), sec))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    if sets:
        print(f"registration.cpd with {sets}")
    print(
        f"before registration: row error {err(xs, ys)[0]:.3f} (subsample), {err(x, y)[0]:.3f}"
        f" (full); surface {err(x, y)[1]:.3f}"
    )
    spacing = np.median(cKDTree(x).query(x, k=2)[0][:, 1])
    print(f"face-x: median nearest-neighbour spacing {spacing:.2f} mm")
    print("| method | points | row error | surface | seconds |\n|---|---|---|---|---|")
    for name, count, row, surface, s in results:
        print(f"| {name} | {count:,} | {row:.3f} | {surface:.3f} | {s:.2f} |")
    base = results[0][4]
    print(
        f"speed-up vs pycpd: {results[1][4] / base:.1f}x, vs probreg: {results[2][4] / base:.1f}x"
    )
    if args.large:
        rng = np.random.default_rng(1)
        big = np.concatenate([x, x[rng.choice(len(x), max(0, args.large - len(x)))]])[: args.large]
        big = big + rng.normal(0, 0.3, big.shape)
        target = big + 3.0 * np.sin(big[:, [1, 2, 0]] / 40.0)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        _, sec = ours(reg, big, target, **sets)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(
            f"ribpath at {args.large:,} <-> {args.large:,} points: {sec:.2f} s, "
            f"peak RSS {max(peak, before) / 1024:.0f} MiB"
        )


if __name__ == "__main__":
    main()
