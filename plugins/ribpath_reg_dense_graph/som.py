"""A self-organizing map whose neighbourhood is geodesic: nodes of one branch pull each other,
never a neighbouring branch's nodes (paper §IV-B, Eqs. 6-8).

Per epoch ``e`` of ``E`` the learning rate and the neighbourhood radius are functions of ``e``
alone (geometric from their start to their end values), so they never compound. Each epoch
draws a fresh random sample of the cloud and walks it in mini-batches; each mini-batch finds its
best-matching units afresh (KD-tree over the current nodes), so BMUs are never stale by more
than one mini-batch, and applies W_i += lr(e) * sum_k theta(bmu_k, i) (P_k - W_i) / max(1,
sum_k theta) with theta = exp(-d_geo(bmu_k, i)^2 / 2 sigma(e)^2), as one matrix product. With
groups, a point's BMU is sought among its own branch's nodes only (its label on P_ct, its
paired piece on P_us), so a coarse alignment's error cannot hand one cartilage's points to the
next one's nodes.

The online updates leave the nodes where the last epochs' samples happened to put them.
``batch_steps`` steps of Kohonen's batch map end the fit: over every point at once, each node
moves to sum_k theta(bmu_k, i) P_k / sum_k theta(bmu_k, i) at the last epoch's radius, towards
the map's fixed point on all the data (on the phantom cohorts this is what let the local fits
built on the nodes be smaller).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

BATCH_CHUNK = 8192  # points per block of a batch-map step (bounds the theta block's memory)


@dataclass(frozen=True)
class Schedule:
    """One SOM fit's schedule; its values come from ``DenseGraphParams.schedule()``, whose
    fields hold the defaults."""

    epochs: int
    lr_start: float
    lr_end: float
    sigma_start_mm: float
    sigma_end_mm: float
    sample: int  # points drawn per epoch
    batch: int  # points per BMU search
    gate_mm: float  # points farther from their BMU are ignored (outliers)
    batch_steps: int  # batch-map steps over all points after the online epochs

    def at(self, epoch: int) -> tuple[float, float]:
        """Learning rate and radius (mm) of ``epoch`` (0-based)."""
        f = epoch / max(self.epochs - 1, 1)
        lr = self.lr_start * (self.lr_end / self.lr_start) ** f
        sigma = self.sigma_start_mm * (self.sigma_end_mm / self.sigma_start_mm) ** f
        return lr, sigma


def fit_som(
    nodes: np.ndarray,
    geodesic_mm: np.ndarray,
    points: np.ndarray,
    schedule: Schedule,
    rng: np.random.Generator,
    groups: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Nodes (N, 3) moved onto ``points`` (M, 3). With ``groups`` = (node group (N,), point
    group (M,)), a point's best-matching unit is sought only among the nodes of its group
    (its cartilage branch); points of group -1 are ignored."""
    w = nodes.astype(float).copy()
    if groups is not None:
        node_group, point_group = groups
        keep = point_group >= 0
        points, point_group = points[keep], point_group[keep]
        members = {g: np.flatnonzero(node_group == g) for g in np.unique(point_group)}
        members = {g: m for g, m in members.items() if len(m)}
    d2 = np.where(np.isfinite(geodesic_mm), geodesic_mm, 1e9) ** 2

    def bmus(p: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if groups is None:
            return cKDTree(w).query(p)
        return _grouped_bmu(w, p, point_group[which], members)

    for epoch in range(schedule.epochs):
        lr, sigma = schedule.at(epoch)
        theta_table = np.exp(-d2 / (2 * sigma * sigma))
        pick = rng.choice(len(points), min(schedule.sample, len(points)), replace=False)
        sample = points[pick]
        for s in range(0, len(sample), schedule.batch):
            p = sample[s : s + schedule.batch]
            dist, bmu = bmus(p, pick[s : s + schedule.batch])
            near = dist <= schedule.gate_mm
            if not near.any():
                continue
            theta = theta_table[bmu[near]]  # (k, N)
            mass = theta.sum(0)
            pull = theta.T @ p[near] - mass[:, None] * w
            w += lr * pull / np.maximum(mass, 1.0)[:, None]
    for _ in range(schedule.batch_steps):  # theta_table is the last epoch's
        mass, pull = np.zeros(len(w)), np.zeros_like(w)
        for s in range(0, len(points), BATCH_CHUNK):
            which = np.arange(s, min(s + BATCH_CHUNK, len(points)))
            dist, bmu = bmus(points[which], which)
            near = dist <= schedule.gate_mm
            theta = theta_table[bmu[near]]
            mass += theta.sum(0)
            pull += theta.T @ points[which][near]
        held = mass > 1e-3  # nodes no point reaches keep their place
        w[held] = pull[held] / mass[held, None]
    return w


def _grouped_bmu(
    w: np.ndarray, p: np.ndarray, group: np.ndarray, members: dict[int, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest node of each point's own group (inf where its group has no nodes)."""
    dist, bmu = np.full(len(p), np.inf), np.zeros(len(p), int)
    for g in np.unique(group):
        if g not in members:
            continue
        sel = group == g
        dist[sel], i = cKDTree(w[members[g]]).query(p[sel])
        bmu[sel] = members[g][i]
    return dist, bmu


def support(nodes: np.ndarray, points: np.ndarray, radius_mm: float) -> np.ndarray:
    """Points of the cloud within ``radius_mm`` of each node."""
    return np.array([len(i) for i in cKDTree(points).query_ball_point(nodes, radius_mm)])
