"""Which points of an observed cartilage cloud (P_us) lie on which branch of an aligned,
labelled template (P_ct): the pairing the graph registrations share.

P_us knows only left, right (and the compounded sternum); the template knows every branch.
Each side of P_us is split into connected pieces (DBSCAN); a piece goes to the aligned template
branch its points lie nearest to, or, when partial volume or noise fused it across two
branches (a third or more of its points nearer another), is split between them by nearest
branch. Deciding per piece rather than per point keeps a coarse alignment's few millimetres
from handing the edge of one cartilage to its neighbour.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

SIDES = {"L": "left", "R": "right"}


def pieces(points: np.ndarray, eps_mm: float, min_points: int) -> list[np.ndarray]:
    """Index arrays of the connected pieces (DBSCAN) of one side's cartilage points."""
    if len(points) < min_points:
        return []
    labels = DBSCAN(eps=eps_mm, min_samples=4).fit_predict(points)
    return [
        np.flatnonzero(labels == k)
        for k in np.unique(labels)
        if k >= 0 and (labels == k).sum() >= min_points
    ]


def match(
    template: dict[str, np.ndarray], parts: list[np.ndarray], points: np.ndarray, gate_mm: float
) -> dict[str, np.ndarray]:
    """Indices into ``points`` of each template branch's share of ``parts``; points farther
    than ``gate_mm`` from every branch are left out."""
    names = list(template)
    if not names:
        return {}
    dist = np.stack([cKDTree(template[n]).query(points)[0] for n in names], axis=1)
    nearest = dist.argmin(axis=1)
    out: dict[str, list[np.ndarray]] = {}
    for piece in parts:
        votes = np.bincount(nearest[piece], minlength=len(names)) / len(piece)
        for b in np.flatnonzero(votes >= 0.35):
            mine = piece[(nearest[piece] == b) & (dist[piece, b] <= gate_mm)]
            if len(mine):
                out.setdefault(names[b], []).append(mine)
    return {name: np.concatenate(p) for name, p in out.items()}


def observed_branches(
    template: dict[str, np.ndarray],
    points: np.ndarray,
    labels: np.ndarray,
    names: dict[int, str],
    eps_mm: float,
    min_points: int,
    gate_mm: float,
) -> dict[str, np.ndarray]:
    """Indices into ``points`` (P_us, labels ``left``/``right`` or branch names) per template
    branch (``template``: aligned points by branch name, ``L2`` ... ``R6``)."""
    out: dict[str, np.ndarray] = {}
    for side, side_name in SIDES.items():
        mine = {n: p for n, p in template.items() if n[:1] == side and n[1:].isdigit()}
        values = [
            v for v, n in names.items() if n == side_name or (n[:1] == side and n[1:].isdigit())
        ]
        on_side = np.flatnonzero(np.isin(labels, values))
        found = match(mine, pieces(points[on_side], eps_mm, min_points), points[on_side], gate_mm)
        out.update({n: on_side[i] for n, i in found.items()})
    return out
