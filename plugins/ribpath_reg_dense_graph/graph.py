"""The template skeleton graph: evenly spaced nodes along each cartilage branch and three
parallel chains over the sternum (where the template shows it), built from the labelled
template cloud (P_ct), with geodesic distances.

Each branch's centre line comes from its points binned along their principal axis (a node is
the mean of its bin); the sternum gets three chains at the same spacing; each branch's
medial end joins its nearest sternum node. Without a sternum (a CT whose field of view ends
below it) the branches are not joined, and geodesics between them are infinite. Geodesic
(graph) distances in millimetres and in hops are precomputed once, so the SOM's neighbourhood
weights are a table lookup.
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


def _sternum_nodes(points: np.ndarray, spacing: float, columns: int = 3):
    """The sternum as ``columns`` parallel chains along its long axis (columns split its
    width into equal shares of points), nodes every ``spacing``; neighbours along a chain and
    across chains are joined."""
    centre, axes, _ = pca_frame(points)
    u, v = ((points - centre) @ axes[:2].T).T
    rows = max(2, round(np.ptp(u) / spacing) + 1)
    iu = np.clip(((u - u.min()) / (np.ptp(u) + 1e-9) * rows).astype(int), 0, rows - 1)
    iv = np.clip(
        np.searchsorted(np.quantile(v, np.linspace(0, 1, columns + 1)[1:-1]), v), 0, columns - 1
    )
    index, nodes = {}, []
    for r in range(rows):
        for c in range(columns):
            sel = (iu == r) & (iv == c)
            if sel.sum() >= 3:
                index[(r, c)] = len(nodes)
                nodes.append(points[sel].mean(0))
    pairs = [
        (k, index[nb])
        for (r, c), k in index.items()
        for nb in ((r + 1, c), (r, c + 1))
        if nb in index
    ]
    return np.array(nodes), pairs


def _layout(sternum: np.ndarray | None, branches: dict[str, np.ndarray], spacing: float):
    """Nodes (one array per part), branch names and edges at one node spacing; without a
    sternum (a CT whose field of view ends below it) the branches stay apart."""
    nodes, branch, pairs = [], [], []
    st_nodes = np.empty((0, 3))
    if sternum is not None:
        st_nodes, st_pairs = _sternum_nodes(sternum, spacing)
        nodes.append(st_nodes)
        branch += [STERNUM] * len(st_nodes)
        pairs += st_pairs
    offset = len(st_nodes)
    for name in sorted(branches):
        chain = _branch_nodes(branches[name], spacing)
        nodes.append(chain)
        branch += [name] * len(chain)
        pairs += [(offset + k, offset + k + 1) for k in range(len(chain) - 1)]
        if len(st_nodes):
            ends = [offset, offset + len(chain) - 1]
            d_end = [np.linalg.norm(st_nodes - chain[k - offset], axis=1).min() for k in ends]
            medial = ends[int(np.argmin(d_end))]
            nearest = int(np.argmin(np.linalg.norm(st_nodes - chain[medial - offset], axis=1)))
            pairs.append((medial, nearest))
        offset += len(chain)
    return nodes, branch, pairs


def template_graph(
    points: np.ndarray, labels: np.ndarray, names: dict[int, str], target_nodes: int
) -> Graph:
    """The graph of a labelled cartilage cloud (branches, and the sternum where the cloud has
    one), about ``target_nodes`` nodes evenly spaced."""
    by_name = {names[v]: points[labels == v] for v in np.unique(labels) if v in names}
    branches = {n: p for n, p in by_name.items() if n != STERNUM and len(p) >= 10}
    sternum = by_name.get(STERNUM)
    sternum = sternum if sternum is not None and len(sternum) >= 10 else None
    if len(branches) < 2:
        raise DataError(
            "moving: the dense graph needs a labelled template cloud with at least two "
            f"cartilage branches of 10 points or more (labels found: {sorted(by_name)})"
        )
    # node spacing: start from the branch lengths and the sternum's (three chains), then
    # rescale until the graph has about target_nodes nodes
    extent = sum(np.ptp((p - p.mean(0)) @ pca_frame(p)[1][0]) for p in branches.values())
    if sternum is not None:
        extent += 3 * 4 * np.sqrt(pca_frame(sternum)[2][0])  # about +-2 SD long
    spacing = float(extent / target_nodes)
    for _ in range(6):
        nodes, branch, pairs = _layout(sternum, branches, spacing)
        n = sum(len(x) for x in nodes)
        if abs(n - target_nodes) <= 0.04 * target_nodes:
            break
        spacing *= (n / target_nodes) ** 0.7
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
