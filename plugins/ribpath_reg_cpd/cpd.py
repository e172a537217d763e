"""Non-rigid Coherent Point Drift (Myronenko & Song 2010), fitted on every point.

The moving cloud Y drifts onto the fixed cloud X as the centroids of a Gaussian mixture whose
displacement field v(y) = G(y, Y) W is smooth (Gaussian kernel of width beta). Clouds are
normalised (zero mean, unit RMS radius) so beta and lambda do not depend on units.

Coarse to fine: EM first runs densely on evenly spread subsamples (at most ``max_points`` per
cloud) while the mixture is wide; the M-step uses the K leading eigenvectors of G (Woodbury),
never an M x N x 3 tensor. EM then goes on over every point of both clouds: the field lives in
the Nystrom features of the coarse kernel (G(y, C) U L^-1/2 over the coarse centres C, exact for
a kernel much wider than their spacing), and the E-step keeps the pairs closer than
``FINE_RADIUS`` sigma (k-d tree), whose Gaussian weight is not negligible, and each fixed
point's nearest moving point however far: cut there, a fixed point left with no partner would
drop out of the fit, and sigma with it would shrink onto ever fewer points until the field
breaks loose. The field is
evaluated anywhere, so any template point (a waypoint) moves by the same fitted deformation.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

FINE_RADIUS = 3.0  # E-step pairs within this many sigma: a dropped pair weighs < e^-4.5
FINE_MODES = 1e-3  # the fine level fits kernel modes at least this share of the leading one
# a 3-D Gaussian residual cut at FINE_RADIUS sigma keeps this share of its mean square
# (E[r^2 | r < R sigma] = 3 sigma^2 F_5(R^2) / F_3(R^2), F_k the chi-square CDF), by which
# sigma^2 from the kept pairs alone would shrink at every step
KEPT_SPREAD = float(chi2.cdf(FINE_RADIUS**2, 5) / chi2.cdf(FINE_RADIUS**2, 3))
BLOCK = 8192  # rows of a kernel block (memory: BLOCK x centres floats)


@dataclass(frozen=True)
class CpdResult:
    centre: np.ndarray  # normalisation: x_norm = (x - centre) / scale
    scale: float
    basis: np.ndarray  # subsampled moving points (normalised), the kernel's centres
    weights: np.ndarray  # W, (M, 3)
    beta: float
    sigma2: float
    iterations: int

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Move any points (in the moving cloud's frame, mm) by the fitted deformation."""
        y = (np.asarray(points, float) - self.centre) / self.scale
        out = np.empty_like(y)
        for start in range(0, len(y), BLOCK):  # float64: the weights cancel to a small field
            block = y[start : start + BLOCK]
            out[start : start + BLOCK] = block + _gauss(block, self.basis, self.beta) @ self.weights
        return out * self.scale + self.centre


def _sqdist(a: np.ndarray, b: np.ndarray, factor: float = 1.0) -> np.ndarray:
    """Squared distances times ``factor`` as one matrix product:
    [a, |a|^2, 1] . factor [-2b, 1, |b|^2] (clipped at 0, rounding aside)."""
    one_a, one_b = np.ones((len(a), 1), a.dtype), np.ones((len(b), 1), b.dtype)
    left = np.hstack([a, (a * a).sum(1, keepdims=True), one_a])
    right = np.hstack([-2.0 * b, one_b, (b * b).sum(1, keepdims=True)]) * factor
    d = left @ right.T
    return np.maximum(d, 0.0, out=d) if factor > 0 else np.minimum(d, 0.0, out=d)


def _gauss(a: np.ndarray, b: np.ndarray, beta: float) -> np.ndarray:
    return _parallel_exp(_sqdist(a, b, a.dtype.type(-0.5 / (beta * beta))))


WORKERS = os.cpu_count() or 1
_POOL = ThreadPoolExecutor(max_workers=WORKERS)


def _parallel_exp(a: np.ndarray) -> np.ndarray:
    """exp(a) in place, row blocks on every core (numpy releases the GIL)."""
    blocks = np.array_split(np.arange(len(a)), WORKERS)

    def one(rows: np.ndarray) -> None:
        part = a[rows[0] : rows[-1] + 1]
        np.exp(part, out=part)

    list(_POOL.map(one, [b for b in blocks if len(b)]))
    return a


def leading_eigen(g: np.ndarray, rank: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``rank`` leading eigenpairs of a symmetric PSD matrix (randomised range finder with
    power iterations, Halko et al. 2011; deterministic)."""
    m = len(g)
    if rank >= m // 2:
        vals, vecs = np.linalg.eigh(g)
        return np.maximum(vals, 1e-12), vecs
    omega = np.random.default_rng(0).standard_normal((m, rank + 20))
    q, _ = np.linalg.qr(g @ omega)
    for _ in range(2):
        q, _ = np.linalg.qr(g @ q)
    vals, small = np.linalg.eigh(q.T @ g @ q)
    vecs = q @ small
    keep = np.argsort(vals)[::-1][:rank]
    return np.maximum(vals[keep], 1e-12), vecs[:, keep]


def farthest_subsample(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` points spread evenly over the cloud (deterministic)."""
    n = len(points)
    if n <= count:
        return np.arange(n)
    # a voxel grid keeps the spread, then an even pick along the sorted cells
    lo, hi = points.min(0), points.max(0)
    cell = float(np.prod(np.maximum(hi - lo, 1e-9)) / count) ** (1 / 3)
    keys = np.floor((points - lo) / cell).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    first = np.sort(first)
    if len(first) >= count:
        return first[np.linspace(0, len(first) - 1, count).astype(int)]
    rest = np.setdiff1d(np.arange(n), first)
    extra = rest[np.linspace(0, len(rest) - 1, count - len(first)).astype(int)]
    return np.sort(np.concatenate([first, extra]))


def start_sigma2(y: np.ndarray, x: np.ndarray) -> float:
    """The mixture's starting variance: the clouds' mean squared nearest-point distance, both
    ways, per coordinate. Myronenko & Song start from the mean of all M x N squared distances,
    a mixture as wide as the cloud that forgets how well the clouds already sit; CPD here
    starts from the coarse alignment, and from that wide start it slid a real CT's cartilages
    some 10 mm along themselves when the alignment had left 0.2 mm (benchmarks/
    bench_alignment_real.py). Clouds far apart still start wide: their distances are large."""
    near_y = cKDTree(x).query(y, workers=-1)[0]
    near_x = cKDTree(y).query(x, workers=-1)[0]
    return max(float((np.mean(near_y**2) + np.mean(near_x**2)) / 6.0), 1e-10)


def cpd_nonrigid(
    moving: np.ndarray,
    fixed: np.ndarray,
    beta: float = 2.0,
    lam: float = 2.0,
    w: float = 0.1,
    max_iterations: int = 150,
    tolerance: float = 1e-5,
    max_points: int = 3000,
    rank: int = 150,
) -> CpdResult:
    """Fit the non-rigid CPD deformation of ``moving`` onto ``fixed`` (both N x 3, mm).

    ``max_iterations`` and ``tolerance`` apply to each of the two levels; the fine level runs
    only when a cloud has more than ``max_points`` points."""
    centre = moving.mean(0)
    scale = float(np.sqrt(((moving - centre) ** 2).sum(1).mean()))
    y_all = (moving - centre) / scale
    x_all = (fixed - centre) / scale
    y = y_all[farthest_subsample(y_all, max_points)]
    x = x_all[farthest_subsample(x_all, max_points)]
    vals, vecs = leading_eigen(_gauss(y, y, beta), rank)
    sigma2 = start_sigma2(y, x)
    wgt, sigma2, iterations = _coarse(y, x, vals, vecs, sigma2, lam, w, max_iterations, tolerance)
    if len(y) < len(y_all) or len(x) < len(x_all):
        wgt, sigma2, more = _fine(
            y_all, x_all, y, vals, vecs, wgt, sigma2, beta, lam, w, max_iterations, tolerance
        )
        iterations += more
    # v(p) = G(p, Y) W' with W' = Q Q^T W reproduces the low-rank field exactly at the centres
    # (G Q = Q Lambda) and extends it smoothly everywhere else
    field = vecs @ (vecs.T @ wgt)
    return CpdResult(centre, scale, y, field, beta, sigma2 * scale * scale, iterations)


def _coarse(
    y: np.ndarray,
    x: np.ndarray,
    vals: np.ndarray,
    vecs: np.ndarray,
    sigma2: float,
    lam: float,
    w: float,
    max_iterations: int,
    tolerance: float,
) -> tuple[np.ndarray, float, int]:
    """Dense EM on the subsamples: the weights W (M x 3), sigma^2 and the iterations run."""
    m, n, d = len(y), len(x), 3
    wgt = np.zeros((m, d))
    t = y.copy()
    x2 = (x * x).sum(1)
    iterations = 0
    x32 = x.astype(np.float32)
    x1 = np.hstack([np.ones((n, 1), np.float32), x32])
    while iterations < max_iterations:
        iterations += 1
        # E-step: posterior P_mn = k_mn / (sum_m k_mn + c), never stored: its sums come from
        # one product with [1, X] / den (float32: the heavy part, three passes over M x N)
        k_mn = _parallel_exp(_sqdist(t.astype(np.float32), x32, np.float32(-0.5 / sigma2)))
        c = (2 * np.pi * sigma2) ** (d / 2) * w / (1 - w) * m / n
        column = k_mn.sum(0)
        inverse = np.float32(1.0) / (column + np.float32(c))
        sums = (k_mn @ (x1 * inverse[:, None])).astype(float)
        p1, px, pt1 = sums[:, 0], sums[:, 1:], (column * inverse).astype(float)
        np_ = p1.sum()
        # M-step (low-rank Woodbury): W = (dP G + s I)^-1 (PX - dP Y), s = lambda sigma^2
        s = lam * sigma2
        f = px - p1[:, None] * y
        inner = s * np.diag(1.0 / vals) + vecs.T @ (p1[:, None] * vecs)
        wgt = (f - p1[:, None] * (vecs @ np.linalg.solve(inner, vecs.T @ f))) / s
        t = y + vecs @ (vals[:, None] * (vecs.T @ wgt))
        old = sigma2
        sigma2 = float((pt1 @ x2 - 2.0 * np.sum(px * t) + p1 @ (t * t).sum(1)) / (np_ * d))
        sigma2 = max(sigma2, 1e-10)
        if abs(old - sigma2) < tolerance * old:
            break
    return wgt, sigma2, iterations


def _fine(
    y: np.ndarray,
    x: np.ndarray,
    centres: np.ndarray,
    vals: np.ndarray,
    vecs: np.ndarray,
    wgt: np.ndarray,
    sigma2: float,
    beta: float,
    lam: float,
    w: float,
    max_iterations: int,
    tolerance: float,
) -> tuple[np.ndarray, float, int]:
    """EM over every point, from the coarse fit; returns weights on the coarse centres.

    With features phi(p) = G(p, C) Q L^-1/2 the field is v = phi b and its CPD penalty
    tr(W^T G W) is |b|^2, so the M-step is (Phi^T dP Phi + s I) b = Phi^T (PX - dP Y)."""
    m, n, d = len(y), len(x), 3
    keep = vals >= FINE_MODES * vals.max()
    vals, vecs = vals[keep], vecs[:, keep]
    project = vecs / np.sqrt(vals)
    phi = np.empty((m, len(vals)), np.float32)  # float32: the M x K products
    for start in range(0, m, BLOCK):
        phi[start : start + BLOCK] = _gauss(y[start : start + BLOCK], centres, beta) @ project
    b = np.sqrt(vals)[:, None] * (vecs.T @ wgt)  # the coarse field, in these features
    t = y + phi @ b
    tree_x = cKDTree(x)
    x2 = (x * x).sum(1)
    iterations = 0
    while iterations < max_iterations:
        iterations += 1
        rows, cols, dist = _pairs(cKDTree(t), tree_x, FINE_RADIUS * np.sqrt(sigma2))
        k = np.exp(dist**2 * (-0.5 / sigma2))
        c = (2 * np.pi * sigma2) ** (d / 2) * w / (1 - w) * m / n
        p = k / (np.bincount(cols, k, minlength=n) + c)[cols]
        p1, pt1 = np.bincount(rows, p, minlength=m), np.bincount(cols, p, minlength=n)
        px = np.stack([np.bincount(rows, p * x[cols, j], minlength=m) for j in range(d)], 1)
        s = lam * sigma2
        root = phi * np.sqrt(p1, dtype=np.float32)[:, None]
        gram = (root.T @ root).astype(float) + s * np.eye(len(vals))
        rhs = phi.T @ (px - p1[:, None] * y).astype(np.float32)
        b = np.linalg.solve(gram, rhs.astype(float))
        t = y + phi @ b.astype(np.float32)
        old = sigma2
        spread = float(pt1 @ x2 - 2.0 * np.sum(px * t) + p1 @ (t * t).sum(1))
        sigma2 = max(spread / (p1.sum() * d * KEPT_SPREAD), 1e-10)
        if abs(old - sigma2) < tolerance * old:
            break
    # weights on the centres, v(p) = G(p, C) Q L^-1/2 b: already in the span of Q
    return vecs @ (b / np.sqrt(vals)[:, None]), sigma2, iterations


def _pairs(
    tree_t: cKDTree, tree_x: cKDTree, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The E-step's (moving row, fixed row, distance) pairs: all closer than ``radius``, and
    each fixed point's nearest moving point where none is."""
    pairs = tree_t.sparse_distance_matrix(tree_x, radius, output_type="coo_matrix")
    lone = np.flatnonzero(np.bincount(pairs.col, minlength=tree_x.n) == 0)
    near_d, near_i = tree_t.query(tree_x.data[lone], workers=-1)
    return (
        np.concatenate([pairs.row, near_i]),
        np.concatenate([pairs.col, lone]),
        np.concatenate([pairs.data, near_d]),
    )


def nearest_residual(points: np.ndarray, fixed: np.ndarray) -> float:
    """Mean distance from moved points to the fixed cloud (mm), a fit diagnostic."""
    return float(cKDTree(fixed).query(points, workers=-1)[0].mean())
