"""A chest's plane of left-right symmetry, and rigid fits that keep one such plane on another.

A costal arch repeats every cartilage level, so a rigid fit of a template onto a patient can
turn in the chest's plane until one side sits a whole level off and still pair well. Both
arches of one person mirror each other closely, far more closely than two people's arches match:
the mid-sagittal plane each cloud has of itself pins that turn. The plane is found by mirroring
the cloud through a first guess and fitting the mirror image back onto the cloud (ICP, left
onto right); the fitted improper motion is a reflection through the better plane.

Both fits pair points under rules open3d's ICP has no room for (a mirrored left point only
with a right one; a motion with one axis held), so they are written here, on SciPy's k-d tree
and the host's Kabsch fit.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ribpath.geometry import kabsch

# an ICP's motion is fixed by a few hundred well-spread pairs: every k-th point of a larger
# cloud gives the same fit, at a fraction of the time
FIT_POINTS = 1500
STERNUM = 2  # a point's part: +1 left, -1 right, 2 sternum, 0 unnamed, +-(LEVEL + k) a side's k
LEVEL = 100


def part_code(side: int, level: int = 0) -> int:
    """The part of a point on ``side`` (+1 left, -1 right) at cartilage ``level`` (0: unknown)."""
    return side * (LEVEL + level) if level else side


def side_of(parts: np.ndarray) -> np.ndarray:
    """+1 left, -1 right, 0 for the sternum and unnamed points."""
    parts = np.asarray(parts)
    return np.where((np.abs(parts) == 1) | (np.abs(parts) >= LEVEL), np.sign(parts), 0)


def compatible(part: int, parts: np.ndarray) -> np.ndarray:
    """Which of ``parts`` a point of ``part`` may pair with: its own part and unnamed points;
    a side's points of unknown level with any of that side's and the reverse. A part the
    other cloud holds nothing of (no point of that side, or no sternum) pairs with any."""
    parts = np.asarray(parts)
    if part == 0:
        return np.ones(len(parts), bool)
    ok = (parts == 0) | (parts == part)
    if part == STERNUM:
        return ok if (parts == part).any() else np.ones(len(parts), bool)
    side, sides = int(np.sign(part)), side_of(parts)
    if not (sides == side).any():
        return np.ones(len(parts), bool)
    return ok | (sides == side) if abs(part) == 1 else ok | (parts == side)


class Partners:
    """Nearest partners among a cloud's points under their parts (``compatible``): a point
    named left, right, sternum or a side's cartilage level pairs only with points it may."""

    def __init__(self, points: np.ndarray, parts: np.ndarray | None = None) -> None:
        self.points = np.asarray(points, float)
        self.parts = np.zeros(len(self.points), int) if parts is None else np.asarray(parts)
        self.trees: dict[int, tuple[cKDTree, np.ndarray]] = {}

    def _tree(self, part: int) -> tuple[cKDTree, np.ndarray]:
        if part not in self.trees:
            index = np.flatnonzero(compatible(part, self.parts))
            self.trees[part] = (cKDTree(self.points[index]), index)
        return self.trees[part]

    def query(
        self, points: np.ndarray, parts: np.ndarray | None, gate: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each point's distance to its partner (inf beyond ``gate``) and the partner's index
        (valid where the distance is finite)."""
        parts = np.zeros(len(points), int) if parts is None else np.asarray(parts)
        dist, idx = np.full(len(points), np.inf), np.zeros(len(points), int)
        for k in np.unique(parts):
            sel = parts == k
            tree, index = self._tree(int(k))
            if not len(index):
                continue
            d, i = tree.query(points[sel], distance_upper_bound=gate)
            ok = np.isfinite(d)
            dist[np.flatnonzero(sel)[ok]] = d[ok]
            idx[np.flatnonzero(sel)[ok]] = index[i[ok]]
        return dist, idx

    def share(self, points: np.ndarray, parts: np.ndarray | None, gate: float) -> float:
        """The fraction of ``points`` with a partner within ``gate``."""
        return float(np.isfinite(self.query(points, parts, gate)[0]).mean())


def reflection(normal: np.ndarray, offset: float) -> np.ndarray:
    """The 4 x 4 reflection through the plane ``normal . x = offset``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    m = np.eye(4)
    m[:3, :3] -= 2.0 * np.outer(n, n)
    m[:3, 3] = 2.0 * offset * n
    return m


def mirror_plane(
    points: np.ndarray,
    sides: np.ndarray,
    normal: np.ndarray,
    gate_mm: float,
    iterations: int = 40,
) -> tuple[np.ndarray, float, float]:
    """The plane of mirror symmetry of ``points`` nearest the first guess ``normal`` (through
    their centroid): unit normal (same sense as the guess), offset (mm), and the share of
    mirrored points that land within ``gate_mm`` of a partner (how symmetric the cloud is).

    ``sides`` (+1 left, -1 right, 0 unnamed) keeps partners honest: a mirrored left point
    pairs only with a right one and the reverse; unnamed points pair with unnamed ones."""
    step = max(1, len(points) // FIT_POINTS)
    pts, sides = np.asarray(points, float)[::step], np.asarray(sides)[::step]
    centre = pts.mean(axis=0)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    d = float(n @ centre)
    groups = [(k, -k if k else 0) for k in (1, -1, 0) if (sides == k).sum() >= 3]
    trees = {k: cKDTree(pts[sides == k]) for k in (1, -1, 0) if (sides == k).sum() >= 3}
    if any(j not in trees for _, j in groups):  # a side without its partner: pair freely
        groups, trees, sides = [(0, 0)], {0: cKDTree(pts)}, np.zeros(len(pts), int)
    share = 0.0
    for i in range(iterations):
        mirror = reflection(n, d)
        moved = pts @ mirror[:3, :3].T + mirror[:3, 3]
        src, dst = [], []
        gate = 3 * gate_mm if i < iterations // 2 else gate_mm
        for k, j in groups:
            sel = sides == k
            dist, idx = trees[j].query(moved[sel], distance_upper_bound=gate)
            ok = np.isfinite(dist)
            src.append(moved[sel][ok])
            dst.append(trees[j].data[idx[ok]])
        src_all, dst_all = np.concatenate(src), np.concatenate(dst)
        share = len(src_all) / len(pts)
        if len(src_all) < 10:
            break
        s = kabsch(src_all, dst_all) @ mirror
        values, vectors = np.linalg.eig(s[:3, :3])
        new = np.real(vectors[:, int(np.argmin(np.abs(values + 1.0)))])
        new /= np.linalg.norm(new)
        new = new if new @ n >= 0 else -new
        offset = float(new @ (centre + s[:3, :3] @ centre + s[:3, 3]) / 2.0)
        settled = i >= iterations // 2 and np.abs(new - n).max() < 1e-6 and abs(offset - d) < 1e-3
        n, d = new, offset
        if settled:  # the fine stage has converged
            break
    return n, d, share


def symmetry_frame(
    points: np.ndarray, normal: np.ndarray, offset: float, up: np.ndarray
) -> np.ndarray:
    """4 x 4 map from a cloud's own frame to the world: origin on the symmetry plane under
    the centroid, first axis the plane's normal, second the widest spread within the plane
    (signed towards ``up``), third their cross product."""
    pts = np.asarray(points, float)
    n = np.asarray(normal, float)
    centre = pts.mean(axis=0)
    origin = centre - (n @ centre - offset) * n
    flat = (pts - centre) - np.outer((pts - centre) @ n, n)
    _, _, vt = np.linalg.svd(flat, full_matrices=False)
    second = vt[0] - (vt[0] @ n) * n
    second /= np.linalg.norm(second)
    if second @ up < 0:
        second = -second
    m = np.eye(4)
    m[:3, :3] = np.column_stack([n, second, np.cross(n, second)])
    m[:3, 3] = origin
    return m


def planar_fit(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The 4 x 4 motion that keeps the first axis fixed in direction (a turn about it and any
    translation) and minimises the squared distance source -> target (rows correspond)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    a, b = source[:, 1:] - cs[1:], target[:, 1:] - ct[1:]
    h = a.T @ b
    angle = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, ct - r @ cs
    return m


def planar_icp(
    moving: np.ndarray,
    fixed: np.ndarray,
    start: np.ndarray,
    max_mm: float,
    iterations: int,
    moving_parts: np.ndarray | None = None,
    fixed_parts: np.ndarray | None = None,
) -> np.ndarray:
    """ICP restricted to ``planar_fit``'s motions: ``moving`` (at most ``FIT_POINTS`` of its
    points, evenly picked, each finding a partner of ``fixed`` within ``max_mm``) from
    ``start``, until a step moves less than a micrometre; the 4 x 4 map of ``moving``."""
    partners = Partners(fixed, fixed_parts)
    every = max(1, len(moving) // FIT_POINTS)
    moving = moving[::every]
    parts = None if moving_parts is None else np.asarray(moving_parts)[::every]
    m = start.copy()
    for _ in range(iterations):
        moved = moving @ m[:3, :3].T + m[:3, 3]
        dist, idx = partners.query(moved, parts, max_mm)
        ok = np.isfinite(dist)
        if ok.sum() < 3:
            break
        step = planar_fit(moved[ok], fixed[idx[ok]])
        m = step @ m
        if np.abs(step[:3, 3]).max() < 1e-3 and np.abs(step[:3, :3] - np.eye(3)).max() < 1e-5:
            break
    return m
