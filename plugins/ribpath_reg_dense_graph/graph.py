"""The template skeleton graph: evenly spaced nodes along each cartilage branch and a lattice
over the sternum, built from the labelled template cloud (P_ct), with geodesic distances.

Each branch's centre line comes from its points binned along their principal axis (a node is
the mean of its bin); the sternum gets a lattice at the same spacing; each branch's medial end
joins its nearest sternum node. Geodesic (graph) distances in millimetres and in hops are
precomputed once, so the SOM's neighbourhood weights are a table lookup.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import shortest_path

from ribpath import DataError
from ribpath.geometry import pca_frame

STERNUM = "sternum"


@dataclass
class Graph:
    """Nodes (N, 3), their branch names, undirected edges (E, 2) and geodesic distances."""

    nodes: np.ndarray
    branch: np.ndarray  # (N,) str
    edges: np.ndarray
    geodesic_mm: np.ndarray  # (N, N)
    hops: np.ndarray  # (N, N)

    def ring(self, i: int, rings: int, at_least: int = 4) -> np.ndarray:
        """Nodes within ``rings`` hops of node ``i`` (itself included); at least
        ``at_least`` nodes (the geodesically nearest) so a rigid fit is defined."""
        near = np.flatnonzero(self.hops[i] <= rings)
        if len(near) >= at_least:
            return near
        return np.argsort(self.geodesic_mm[i], kind="stable")[:at_least]


def _branch_nodes(points: np.ndarray, spacing: float) -> np.ndarray:
    """Centre line of one branch: bins of ``spacing`` along the principal axis, bin means."""
    centre, axes, _ = pca_frame(points)
    t = (points - centre) @ axes[0]
    count = max(3, round(np.ptp(t) / spacing) + 1)
    edges = np.linspace(t.min(), t.max() + 1e-9, count + 1)
    which = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, count - 1)
    nodes = [points[which == k].mean(0) for k in range(count) if (which == k).any()]
    return np.array(nodes)


def _sternum_nodes(points: np.ndarray, spacing: float) -> tuple[np.ndarray, list[tuple]]:
    """A lattice over the sternum: cells of ``spacing`` in its principal plane with at least
    three points; a node is its cell's mean; 4-neighbour cells are joined."""
    centre, axes, _ = pca_frame(points)
    uv = (points - centre) @ axes[:2].T
    ij = np.floor((uv - uv.min(0)) / spacing).astype(int)
    cells, inverse, counts = np.unique(ij, axis=0, return_inverse=True, return_counts=True)
    keep = counts >= 3
    index = {tuple(c): k for k, c in enumerate(cells[keep])}
    sums = np.zeros((len(cells), 3))
    np.add.at(sums, inverse.ravel(), points)
    nodes = sums[keep] / counts[keep, None]
    pairs = []
    for (a, b), k in index.items():
        for nb in ((a + 1, b), (a, b + 1)):
            if nb in index:
                pairs.append((k, index[nb]))
    return nodes, pairs


def template_graph(
    points: np.ndarray, labels: np.ndarray, names: dict[int, str], target_nodes: int
) -> Graph:
    """The graph of a labelled cartilage cloud (sternum plus branches), about ``target_nodes``
    nodes evenly spaced."""
    by_name = {names[v]: points[labels == v] for v in np.unique(labels) if v in names}
    branches = {n: p for n, p in by_name.items() if n != STERNUM and len(p) >= 10}
    if STERNUM not in by_name or len(by_name[STERNUM]) < 10 or len(branches) < 2:
        raise DataError(
            "moving: the dense graph needs a labelled template cloud with a 'sternum' and at "
            f"least two cartilage branches (labels found: {sorted(by_name)})"
        )
    # node spacing from the total skeleton length: branch extents plus the sternum's area
    extent = {n: np.ptp((p - p.mean(0)) @ pca_frame(p)[1][0]) for n, p in branches.items()}
    s_var = pca_frame(by_name[STERNUM])[2]
    s_len, s_wid = 4 * np.sqrt(s_var[:2])  # about +-2 SD
    # solve sum(extent)/s + (s_len/s)*(s_wid/s) = target for s
    a, b, c = float(target_nodes), -float(sum(extent.values())), -float(s_len * s_wid)
    spacing = float((-b + np.sqrt(b * b - 4 * a * c)) / (2 * a))
    nodes, branch, pairs = [], [], []
    st_nodes, st_pairs = _sternum_nodes(by_name[STERNUM], spacing)
    nodes.append(st_nodes)
    branch += [STERNUM] * len(st_nodes)
    pairs += st_pairs
    offset = len(st_nodes)
    for name in sorted(branches):
        chain = _branch_nodes(branches[name], spacing)
        nodes.append(chain)
        branch += [name] * len(chain)
        pairs += [(offset + k, offset + k + 1) for k in range(len(chain) - 1)]
        ends = [offset, offset + len(chain) - 1]
        d_end = [np.linalg.norm(st_nodes - chain[k - offset], axis=1).min() for k in ends]
        medial = ends[int(np.argmin(d_end))]
        pairs.append(
            (medial, int(np.argmin(np.linalg.norm(st_nodes - chain[medial - offset], axis=1))))
        )
        offset += len(chain)
    all_nodes = np.concatenate(nodes)
    edges = np.array(pairs, int)
    return Graph(all_nodes, np.array(branch), edges, *_geodesics(all_nodes, edges))


def _geodesics(nodes: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(nodes)
    length = np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1)
    w = sp.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    mm = shortest_path(w, directed=False)
    hops = shortest_path(w, directed=False, unweighted=True)
    return mm, hops
