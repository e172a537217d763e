"""Dense-graph registration speed on 30k-point clouds, beside a straightforward loop SOM.

    python benchmarks/bench_dense_graph.py --points 30000

Template: a phantom template's labelled cartilage 2-5 + sternum surface; patient: another
subject's, in the robot frame, partial as a sweep sees it; both resampled to ``--points`` points
(jittered copies, 0.3 mm). Times the whole ``registration.dense-graph`` run (graph, both SOM
fits, local fits, warp of the template, the stored displacement field), then the SOM fits
alone (the P_ct fit: each point's BMU among its own branch's nodes) against a loop
implementation of the same algorithm: one sample at a time, its BMU by a loop over the nodes
and the update by a loop over the nodes, as the published research code does, with the same
per-epoch schedule and the same closing batch-map steps (loops again).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from ribpath.pipeline import run_source
from ribpath.registry import Registry
from ribpath.scene import label_names, labelled_points
from ribpath_reg_dense_graph import DenseGraphParams
from ribpath_reg_dense_graph.graph import template_graph
from ribpath_reg_dense_graph.method import branch_index, label_groups, run_dense_graph
from ribpath_reg_dense_graph.som import fit_som


def loop_bmu(w: list, p: list, group: int, node_group) -> tuple[float, int]:
    """Squared distance to, and index of, the nearest node of ``group`` (a loop over nodes)."""
    best, bmu = math.inf, 0
    for i in range(len(w)):
        if node_group[i] != group:
            continue
        d = (w[i][0] - p[0]) ** 2 + (w[i][1] - p[1]) ** 2 + (w[i][2] - p[2]) ** 2
        if d < best:
            best, bmu = d, i
    return best, bmu


def loop_som(nodes, geodesic, points, sch, rng, node_group, point_group) -> np.ndarray:
    w = [list(map(float, n)) for n in nodes]
    n = len(w)
    keep = point_group >= 0
    points, point_group = points[keep], point_group[keep]
    for epoch in range(sch.epochs):
        lr, sigma = sch.at(epoch)
        pick = rng.choice(len(points), min(sch.sample, len(points)), replace=False)
        for p, group in zip(points[pick].tolist(), point_group[pick].tolist(), strict=True):
            best, bmu = loop_bmu(w, p, group, node_group)
            if best > sch.gate_mm**2:
                continue
            row = geodesic[bmu]
            for i in range(n):
                g = row[i]
                if not math.isfinite(g):
                    continue
                t = lr * math.exp(-g * g / (2 * sigma * sigma))
                for k in range(3):
                    w[i][k] += t * (p[k] - w[i][k])
    for _ in range(sch.batch_steps):  # batch map over every point at the last radius
        num, den = [[0.0, 0.0, 0.0] for _ in range(n)], [0.0] * n
        for p, group in zip(points.tolist(), point_group.tolist(), strict=True):
            best, bmu = loop_bmu(w, p, group, node_group)
            if best > sch.gate_mm**2:
                continue
            row = geodesic[bmu]
            for i in range(n):
                if math.isfinite(row[i]):
                    t = math.exp(-row[i] * row[i] / (2 * sigma * sigma))
                    den[i] += t
                    for k in range(3):
                        num[i][k] += t * p[k]
        w = [[c / den[i] for c in num[i]] if den[i] > 1e-3 else w[i] for i in range(n)]
    return np.array(w)


def resample(poly, count: int, rng) -> object:
    pts = np.asarray(poly.points)
    lab = np.asarray(poly.point_data["label"])
    idx = rng.choice(len(pts), count, replace=count > len(pts))
    out = pts[idx] + rng.normal(0, 0.3, (count, 3))
    return labelled_points(out, lab[idx], label_names(poly))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=30_000)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    reg = Registry(only=["ribpath_phantom", "ribpath_align"])
    rng = np.random.default_rng(0)
    template = run_source(reg, "phantom.template", {"seed": 700, "spacing_mm": 4.0})
    patient = run_source(reg, "phantom.patient", {"seed": 701, "frames": 0})
    moving = resample(template.get("gt_cartilage_surface").data, a.points, rng)
    surface = patient.get("gt_cartilage_surface").data
    part = surface.extract_points(np.asarray(surface.point_data["fraction"]) < 0.85)
    fixed = resample(
        labelled_points(part.points, part.point_data["label"], label_names(surface)), a.points, rng
    )
    align = reg.method("alignment.sternum-pca")
    initial, _ = reg.run_method(
        align, {"moving": moving, "fixed": fixed}, reg.make_params(align, {}, "b"), "b"
    )
    inputs = {"moving": moving, "fixed": fixed, "initial": initial["transform"]}
    p = DenseGraphParams()
    times = []
    for _ in range(a.repeats):
        t = time.perf_counter()
        run_dense_graph(inputs, p)
        times.append(time.perf_counter() - t)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(
        f"registration.dense-graph, {a.points} <-> {a.points} points: median "
        f"{np.median(times):.2f} s over {a.repeats}"
    )
    m = np.asarray(moving.points)
    labels, names = np.asarray(moving.point_data["label"]), label_names(moving)
    g = template_graph(m, labels, names, p.nodes)
    branch, node_group = branch_index(g)
    point_group = label_groups(branch, labels, names)
    sch = p.schedule()
    t = time.perf_counter()
    fast = fit_som(
        g.nodes, g.geodesic_mm, m, sch, np.random.default_rng(1), (node_group, point_group)
    )
    t_fast = time.perf_counter() - t
    t = time.perf_counter()
    slow = loop_som(
        g.nodes, g.geodesic_mm, m, sch, np.random.default_rng(1), node_group, point_group
    )
    t_slow = time.perf_counter() - t
    gap = np.linalg.norm(fast - slow, axis=1).mean()
    print(
        f"one SOM fit ({len(g.nodes)} nodes, {sch.epochs} epochs x {sch.sample} samples): "
        f"ribpath {t_fast:.3f} s, loop {t_slow:.1f} s, ratio {t_slow / t_fast:.0f}x; "
        f"mean node distance between the two results {gap:.2f} mm"
    )


if __name__ == "__main__":
    main()
