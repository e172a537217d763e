"""The code behind ribpath_reg_dense_graph's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ribpath import DataError
from ribpath.branches import observed_branches
from ribpath.geometry import check_cloud, field_bounds, kabsch
from ribpath.scene import DisplacementFieldTransform, LinearTransform, label_names, point_labels
from ribpath_reg_dense_graph import DenseGraphParams

from .graph import STERNUM, template_graph
from .som import fit_som, support

MAX_LOCAL_MM = 80.0  # the farthest a local fit reaches for nodes off its chain


class NodeWarp:
    """Blend of per-node rigid transforms: q -> sum_i w_i (R_i q + t_i), w Gaussian in the
    distance from q to node i (its aligned G_ct position), over the nearest nodes."""

    def __init__(self, centres: np.ndarray, mats: np.ndarray, k: int, width: float) -> None:
        self.centres, self.mats = centres, mats
        self.tree = cKDTree(centres)
        self.k, self.width = min(k, len(centres)), width

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, float)
        dist, idx = self.tree.query(q, k=self.k)
        dist, idx = dist.reshape(len(q), -1), idx.reshape(len(q), -1)
        logw = -((dist - dist[:, :1]) ** 2 + 2 * dist[:, :1] * (dist - dist[:, :1]))
        w = np.exp(logw / (2 * self.width**2))  # = exp(-(d^2 - d_min^2) / 2h^2): no underflow
        w /= w.sum(1, keepdims=True)
        m = self.mats[idx]  # (Q, k, 4, 4)
        moved = np.einsum("qkij,qj->qki", m[..., :3, :3], q) + m[..., :3, 3]
        return np.einsum("qk,qki->qi", w, moved)


def branch_index(graph: Any) -> tuple[list[str], np.ndarray]:
    """The graph's branch names (sorted) and each node's index into them."""
    names = sorted(set(graph.branch.tolist()))
    return names, np.array([names.index(b) for b in graph.branch])


def label_groups(branch_names: list[str], labels: np.ndarray, names: dict[int, str]) -> np.ndarray:
    """Branch index of every P_ct point (its label), -1 for labels the graph has no nodes on
    and for the sternum. The sternum's points stay out of the P_ct fit as they stay out of
    the P_us fit (``_us_groups``): where they entered one fit only, they pulled the branches'
    medial nodes towards the sternum through the neighbourhood in G_ct but not in G_us, and
    the transfer moved every waypoint outwards along its cartilages."""
    group = np.full(len(labels), -1)
    for v, n in names.items():
        if n in branch_names and n != STERNUM:
            group[labels == v] = branch_names.index(n)
    return group


def _us_groups(
    branch_names: list[str],
    aligned: np.ndarray,
    labels: np.ndarray,
    names: dict[int, str],
    fixed_poly: Any,
    p: DenseGraphParams,
) -> np.ndarray:
    """Branch index of every P_us point (``ribpath.branches``), -1 for points on no branch.
    The compounded sternum is left out: it is a rectangle joining the innermost cartilage
    ends, not the sternum's surface, so the sternum's nodes follow the branches instead."""
    fixed = np.asarray(fixed_poly.points, float)
    template = {
        n: aligned[labels == v] for v, n in names.items() if n in branch_names and n != STERNUM
    }
    found = observed_branches(
        template,
        fixed,
        np.asarray(fixed_poly.point_data["label"]),
        label_names(fixed_poly),
        p,
    )
    group = np.full(len(fixed), -1)
    for n, idx in found.items():
        group[idx] = branch_names.index(n)
    return group


def _hood(
    i: int, graph: Any, tree: cKDTree, start: np.ndarray, ok: np.ndarray, p: DenseGraphParams
) -> np.ndarray:
    """Nodes of node ``i``'s local fit: its ``rings``-ring and every node within ``local_mm``,
    the supported ones only; the radius grows in 5 mm steps (up to ``MAX_LOCAL_MM``) until it
    holds four of them and they spread ``min_spread_mm`` (RMS) off their main line, since a
    chain alone leaves the roll about it undefined. Past the end of what the sweep saw, a node
    thus moves as the nearest seen part does, not as its unsupported neighbours, which the SOM
    drew into the seen part."""
    radius = p.local_mm
    while True:
        hood = np.union1d(graph.ring(i, p.rings), tree.query_ball_point(start[i], radius))
        held = hood[ok[hood]]
        if len(held) >= 4:
            hood = held
        elif radius < MAX_LOCAL_MM:
            radius += 5.0
            continue
        spread = np.linalg.svd(start[hood] - start[hood].mean(0), compute_uv=False)[1]
        if spread / np.sqrt(len(hood)) >= p.min_spread_mm or radius >= MAX_LOCAL_MM:
            return hood
        radius += 5.0


def _arc(chain: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Arc length (mm) along a branch's ordered nodes ``chain`` of each point's projection: the
    arc at its nearest node plus its offset along the chain's tangent there (so points past
    an end lie beyond its arc range)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(chain, axis=0), axis=1))])
    tangent = np.gradient(chain, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    k = cKDTree(chain).query(points)[1]
    return arc[k] + np.einsum("ij,ij->i", points - chain[k], tangent[k])


def _seen(
    graph: Any,
    node_group: np.ndarray,
    start: np.ndarray,
    ok: np.ndarray,
    aligned: np.ndarray,
    ct_group: np.ndarray,
    fixed: np.ndarray,
    us_group: np.ndarray,
    p: DenseGraphParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Which nodes and which P_ct points lie on the part of each branch the sweep saw. A
    branch's lateral end is open where P_us covers less than ``1 - open_end_share`` of the
    aligned template branch's length (a sweep that stopped short; a patient's shorter
    cartilage or the alignment's slide along it changes the length by less): the template
    branch is then cut as long from its medial end (the one joined to the sternum) as P_us
    is, and the nodes and P_ct points past the cut are out of both fits. Branches without a
    sternum to tell their medial end keep every point."""
    ok, seen = ok.copy(), np.ones(len(aligned), bool)
    joined = set(graph.edges[np.isin(graph.branch[graph.edges], [STERNUM]).any(1)].ravel())
    for g in np.unique(node_group):
        nodes = np.flatnonzero((node_group == g) & (graph.branch != STERNUM))
        ct, us = np.flatnonzero(ct_group == g), fixed[us_group == g]
        if len(nodes) < 2 or not len(ct) or len(us) < p.min_support:
            continue
        medial = [end in joined for end in (nodes[0], nodes[-1])]
        if medial.count(True) != 1:
            continue
        chain = start[nodes] if medial[0] else start[nodes[::-1]]  # from the medial end out
        s_ct, s_node = _arc(chain, aligned[ct]), _arc(chain, start[nodes])
        lo, hi = np.percentile(s_ct, [1, 99])
        us_lo, us_hi = np.percentile(_arc(chain, us), [1, 99])
        if us_hi - us_lo < (1 - p.open_end_share) * (hi - lo):
            cut = lo + (us_hi - us_lo)
            seen[ct] = s_ct <= cut
            ok[nodes] &= s_node <= cut
    return ok, seen


def register(
    moving: np.ndarray,
    labels: np.ndarray,
    names: dict[int, str],
    fixed_poly: Any,
    initial: LinearTransform,
    p: DenseGraphParams,
) -> dict[str, Any]:
    """Both SOM fits, the local transforms and the warp of the template."""
    fixed = np.asarray(fixed_poly.points, float)
    graph = template_graph(moving, labels, names, p.nodes)
    branch_names, node_group = branch_index(graph)
    rng = np.random.default_rng(p.seed)
    sch = p.schedule()
    ct_group = label_groups(branch_names, labels, names)
    g_ct = fit_som(graph.nodes, graph.geodesic_mm, moving, sch, rng, (node_group, ct_group))
    start = initial.apply(g_ct)
    sch_us = replace(
        sch,
        sigma_start_mm=max(p.us_sigma_start_mm, p.sigma_end_mm),
        lr_start=max(p.us_lr_start, p.lr_end),
    )
    aligned = initial.apply(moving)
    us_group = _us_groups(branch_names, aligned, labels, names, fixed_poly, p)
    sup = np.zeros(len(start), int)
    for g in np.unique(node_group):
        on = node_group == g
        sup[on] = support(start[on], fixed[us_group == g], p.support_mm)
    ok = sup >= p.min_support
    ok, ct_seen = _seen(graph, node_group, start, ok, aligned, ct_group, fixed, us_group, p)
    # nodes no P_us point supports are no best-matching unit of the P_us fit: where the sweep
    # stopped short of a cartilage's end they would crowd into the part it saw
    fit_group = np.where(ok, node_group, -1)
    if not ct_seen[ct_group >= 0].all():  # G_ct again on what the sweep saw: both maps end alike
        seen_group = np.where(ct_seen, ct_group, -1)
        g_seen = fit_som(graph.nodes, graph.geodesic_mm, moving, sch, rng, (fit_group, seen_group))
        g_ct = np.where(ok[:, None], g_seen, g_ct)
        start = initial.apply(g_ct)
    g_us = fit_som(start, graph.geodesic_mm, fixed, sch_us, rng, (fit_group, us_group))
    tree = cKDTree(start)
    hoods = [_hood(i, graph, tree, start, ok, p) for i in range(len(start))]
    mats = np.stack([kabsch(start[h], g_us[h]) for h in hoods])
    warp = NodeWarp(start, mats, p.blend_nodes, p.blend_mm)
    unsupported = np.flatnonzero(~ok)
    branches = sorted(
        str(b)
        for b in np.unique(graph.branch)
        if b != STERNUM and (sup[graph.branch == b] < p.min_support).mean() > 0.5
    )
    return {
        "graph": graph,
        "g_ct": g_ct,
        "g_us": g_us,
        "support": sup,
        "warp": lambda q: warp(initial.apply(q)),
        "unsupported": unsupported,
        "unsupported_branches": branches,
    }


def run_dense_graph(inputs: Mapping[str, Any], p: DenseGraphParams) -> dict[str, Any]:
    """Register the labelled template cloud onto P_us through the two graphs."""
    moving_poly, fixed_poly = inputs["moving"], inputs["fixed"]
    moving = np.asarray(moving_poly.points, float)
    fixed = np.asarray(fixed_poly.points, float)
    check_cloud(moving, "moving", 20)
    check_cloud(fixed, "fixed", 20)
    labels, names = point_labels(moving_poly)
    if labels is None:
        raise DataError("moving: the dense graph needs the template cloud's labels (P_ct)")
    if point_labels(fixed_poly)[0] is None:
        raise DataError("fixed: the dense graph needs P_us labelled by side (compounding)")
    initial = inputs.get("initial") or LinearTransform.identity()
    fit = register(moving, labels, names, fixed_poly, initial, p)
    moved = fit["warp"](moving)
    transform = DisplacementFieldTransform.from_function(
        fit["warp"],
        *field_bounds(moving),
        p.grid_mm,
        native={
            "g_ct": fit["g_ct"],
            "g_us": fit["g_us"],
            "edges": fit["graph"].edges,
            "support": fit["support"],
        },
    )
    out_poly = moving_poly.copy()
    out_poly.points = moved
    graph = fit["graph"]
    residual = cKDTree(fixed).query(moved, distance_upper_bound=p.gate_mm)[0]
    return {
        "transform": transform,
        "moved": out_poly,
        "diagnostics": {
            "nodes": len(graph.nodes),
            "edges": len(graph.edges),
            "unsupported_nodes": [int(i) for i in fit["unsupported"]],
            "unsupported_branches": fit["unsupported_branches"],
            "node_branch": graph.branch.tolist(),
            "residual_mm": float(residual[np.isfinite(residual)].mean()),
            "g_ct": fit["g_ct"].round(3).tolist(),
            "g_us": fit["g_us"].round(3).tolist(),
            "graph_edges": graph.edges.tolist(),
        },
    }


def report_sections(scene: Any) -> list[Any]:
    """Dense graph: both graphs over their clouds, and which nodes had no support."""
    steps = scene.steps(method="registration.dense-graph")
    needed = ("cartilage_points", "us_points")
    if not steps or not all(n in scene for n in needed):
        return []
    from ribpath import ReportSection

    from .figures import graphs_png

    d = steps[-1].get("diagnostics") or {}
    initial = scene.get("alignment").data if "alignment" in scene else LinearTransform.identity()
    template = initial.apply(np.asarray(scene.get("cartilage_points").data.points))
    png = graphs_png(
        template,
        np.asarray(scene.get("us_points").data.points),
        initial.apply(np.array(d["g_ct"])),
        np.array(d["g_us"]),
        np.array(d["graph_edges"]),
        d.get("unsupported_nodes", []),
    )
    rows = [{"measure": k, "value": d[k]} for k in ("nodes", "edges", "residual_mm") if k in d]
    rows.append(
        {
            "measure": "unsupported branches",
            "value": ", ".join(d.get("unsupported_branches", [])) or "none",
        }
    )
    return [
        ReportSection(
            title="Dense skeleton graph (registration.dense-graph)",
            text="G_ct (red, carried by the alignment) and G_us (blue) over their clouds; grey "
            "lines join corresponding nodes; black nodes had no P_us support.",
            table=rows,
            figures=[png],
        )
    ]
