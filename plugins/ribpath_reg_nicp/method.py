"""The code behind ribpath_reg_nicp's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from ribpath.geometry import check_cloud, field_bounds
from ribpath.scene import DisplacementFieldTransform, LinearTransform
from ribpath_reg_nicp import NicpParams


def _subsample(points: np.ndarray, count: int) -> np.ndarray:
    if len(points) <= count:
        return np.arange(len(points))
    return np.linspace(0, len(points) - 1, count).astype(int)


def nicp(moving: np.ndarray, fixed: np.ndarray, p: NicpParams) -> tuple[np.ndarray, np.ndarray]:
    """Graph nodes and their displaced positions (mm).

    Coordinates are centred on the template and scaled to unit RMS radius first, so the affine
    parts are well conditioned and the stiffness schedule means the same for any cloud size or
    position (a robot frame puts the chest half a metre from the origin).
    """
    centre = moving.mean(0)
    scale = float(np.sqrt(((moving - centre) ** 2).sum(1).mean())) or 1.0
    nodes, moved = _nicp((moving - centre) / scale, (fixed - centre) / scale, p, p.gate_mm / scale)
    return nodes * scale + centre, moved * scale + centre


HOLD = 1e-6  # weight of the pull to the current transforms (coordinates scaled to unit RMS)


def _nicp(moving: np.ndarray, fixed: np.ndarray, p: NicpParams, gate: float):
    nodes = moving[_subsample(moving, p.max_points)]
    n = len(nodes)
    _, nb = cKDTree(nodes).query(nodes, k=min(p.neighbours + 1, n))
    pairs = np.unique(
        np.sort(
            np.stack([np.repeat(np.arange(n), nb.shape[1] - 1), nb[:, 1:].reshape(-1)], 1), axis=1
        ),
        axis=0,
    )
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    e = len(pairs)
    incidence = sp.csr_matrix(
        (
            np.r_[np.ones(e), -np.ones(e)],
            (np.r_[np.arange(e), np.arange(e)], np.r_[pairs[:, 0], pairs[:, 1]]),
        ),
        shape=(e, n),
    )
    smooth = sp.kron(incidence, sp.diags([1.0, 1.0, 1.0, p.gamma])).tocsr()
    homog = np.hstack([nodes, np.ones((n, 1))])
    rows = np.repeat(np.arange(n), 4)
    cols = np.arange(4 * n)
    data_d = sp.csr_matrix((homog.reshape(-1), (rows, cols)), shape=(n, 4 * n))
    x = np.tile(np.vstack([np.eye(3), np.zeros((1, 3))]), (n, 1))  # 4n x 3
    tree = cKDTree(fixed)
    for alpha in p.stiffness:
        for _ in range(p.steps_per_stiffness):
            current = data_d @ x
            dist, idx = tree.query(current, workers=-1)
            w = (dist < gate).astype(float)
            wd = sp.diags(w) @ data_d
            a = sp.vstack([alpha * smooth, wd]).tocsc()
            b = np.vstack([np.zeros((4 * e, 3)), w[:, None] * fixed[idx]])
            # a faint pull towards the current transforms: a graph component with no
            # partner within the gate (a part the sweep never saw) has no data term, and
            # without it the system is singular; with it that part keeps its place
            lhs = (a.T @ a + HOLD * sp.identity(4 * n)).tocsc()
            x = np.asarray(spsolve(lhs, a.T @ b + HOLD * x)).reshape(4 * n, 3)
    return nodes, data_d @ x


def run_nicp(inputs: Mapping[str, Any], p: NicpParams) -> dict[str, Any]:
    """Register ``moving`` onto ``fixed`` from ``initial`` (a coarse rigid alignment)."""
    initial = inputs.get("initial") or LinearTransform.identity()
    moving0 = np.asarray(inputs["moving"].points, float)
    fixed = np.asarray(inputs["fixed"].points, float)
    check_cloud(moving0, "moving", 10)
    check_cloud(fixed, "fixed", 10)
    moving = initial.apply(moving0)
    nodes, moved_nodes = nicp(moving, fixed, p)
    shift = moved_nodes - nodes
    tree = cKDTree(nodes)
    k = min(6, len(nodes))

    def deform(q: np.ndarray) -> np.ndarray:
        q = initial.apply(q)
        d, i = tree.query(q, k=k, workers=-1)
        wgt = 1.0 / np.maximum(d, 1e-6) ** 2
        return q + np.einsum("nk,nkc->nc", wgt, shift[i]) / wgt.sum(1, keepdims=True)

    moved = deform(moving0)
    lower, upper = field_bounds(moving0)
    transform = DisplacementFieldTransform.from_function(
        deform, lower, upper, p.grid_mm, native={"nodes": nodes, "displacement": shift}
    )
    out = inputs["moving"].copy()  # keeps labels and other point/field arrays
    out.points = moved
    residual = float(cKDTree(fixed).query(moved, workers=-1)[0].mean())
    return {
        "transform": transform,
        "moved": out,
        "diagnostics": {
            "nodes": len(nodes),
            "iterations": len(p.stiffness) * p.steps_per_stiffness,
            "residual_mm": residual,
        },
    }
