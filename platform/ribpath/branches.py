"""Which points of an observed cartilage cloud (P_us) lie on which branch of an aligned,
labelled template (P_ct): the pairing the graph registrations share.

P_us knows left, right (and the compounded sternum), and each point's branch where the sweep
named the spaces its lines followed; the template knows every branch.
Each side of P_us is first fitted to that side of the aligned template by a rigid ICP (open3d)
whose pairs reach at most a few millimetres: a coarse alignment (one rigid motion for the
whole chest, or a sweep's side the alignment could not refit) can leave a side several
millimetres off, enough to hand the sternal end of
cartilage 6 (which touches 5 there, so one DBSCAN piece holds both) to cartilage 5, or even a
whole cartilage level off, which ICP started a level up or down corrects (the start whose
points lie on the cartilages they name wins, where the sweep named them).
Then each side is split into connected pieces (DBSCAN); a piece goes to the aligned template
branch its points lie nearest to, or, when partial volume or noise fused it across two
branches (a third or more of its points nearer another), is split between them by nearest
branch. Deciding per piece rather than per point keeps a coarse alignment's few millimetres
from handing the edge of one cartilage to its neighbour. A point that names its branch goes to
that branch whenever it lies near it.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from ribpath.geometry import nearest_distances, pca_frame
from ribpath.stages import Params

SIDES = {"L": "left", "R": "right"}


class PairingParams(Params):
    """The pairing's parameters, shared by the methods that pair P_us with template branches."""

    branch_eps_mm: float = Field(
        3.0, gt=0.5, le=20, description="DBSCAN radius splitting P_us into cartilage branches"
    )
    min_branch_points: int = Field(30, ge=5, le=100_000, description="smallest branch piece")
    match_mm: float = Field(
        8.0, gt=0, le=100, description="a piece joins the aligned template branch this near"
    )
    refine_mm: float = Field(
        6.0,
        gt=0,
        le=50,
        description="pairs of the per-side ICP that fits P_us to the aligned template before "
        "its pieces are paired with branches",
    )


def pieces(points: np.ndarray, eps_mm: float, min_points: int) -> list[np.ndarray]:
    """Index arrays of the connected pieces (DBSCAN) of one side's cartilage points."""
    from sklearn.cluster import DBSCAN  # loaded on use: methods declare PairingParams early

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
    from scipy.spatial import cKDTree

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


# a side moved a cartilage level must beat it unmoved by this share of paired points: sides a
# level apart overlap on three of four cartilages, so only a clear gain counts
LEVEL_GAIN = 0.05


# the per-side ICP fits one rigid motion: every k-th point of a larger side gives the same
# motion, at a fraction of the time on dense clouds
ICP_POINTS = 2000


def _icp(points: np.ndarray, template: np.ndarray, max_mm: float) -> np.ndarray:
    """Rigid ICP (open3d, point to point) of ``points`` (at most ``ICP_POINTS`` of them, evenly
    picked) onto ``template``: pairs within twice ``max_mm`` first, then within ``max_mm``;
    all of ``points`` moved."""
    import open3d as o3d

    step = max(1, len(points) // ICP_POINTS)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[::step]))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(template))
    reg = o3d.pipelines.registration
    m = np.eye(4)
    for gate in (2 * max_mm, max_mm):
        fit = reg.registration_icp(
            cloud,
            target,
            gate,
            m,
            reg.TransformationEstimationPointToPoint(),
            reg.ICPConvergenceCriteria(max_iteration=50),
        )
        m = np.asarray(fit.transformation)
    return points @ m[:3, :3].T + m[:3, 3]


def _paired_share(a: np.ndarray, b: np.ndarray, max_mm: float) -> float:
    """Mean of the shares of ``a`` near ``b`` and of ``b`` near ``a``."""
    near_b = nearest_distances(a, b) < max_mm
    near_a = nearest_distances(b, a) < max_mm
    return float((near_b.mean() + near_a.mean()) / 2)


# a side's fit is judged by its points' names, not by nearness, when this many name their cartilage
MIN_NAMED = 20


def _agreement(points: np.ndarray, own: np.ndarray, template: dict[str, np.ndarray]) -> float:
    """Share of ``points`` whose nearest template branch is the one they name (``own``)."""
    names = list(template)
    dist = np.stack([nearest_distances(points, template[n]) for n in names], axis=1)
    return float((np.asarray(names)[dist.argmin(axis=1)] == own).mean())


def _level(template: dict[str, np.ndarray]) -> np.ndarray:
    """One cartilage level, as a vector: the mean step between the centroids of the template's
    consecutive cartilages (by number), or, where it names fewer than two, a third of the
    side's span along its second principal axis."""
    at = {int(n[1:]): pts.mean(0) for n, pts in template.items() if n[1:].isdigit()}
    steps = [at[k + 1] - at[k] for k in at if k + 1 in at]
    if steps:
        return np.mean(steps, axis=0)
    whole = np.concatenate(list(template.values()))
    centre, axes, _ = pca_frame(whole)
    return axes[1] * np.ptp((whole - centre) @ axes[1]) / 3


def refine_side(
    points: np.ndarray,
    template: dict[str, np.ndarray],
    max_mm: float,
    own: np.ndarray | None = None,
) -> np.ndarray:
    """``points`` (one side of P_us) fitted onto ``template`` (that side of the aligned
    template, by branch) by rigid ICP, coarse to fine, so a side the coarse alignment left
    turned is caught and then fitted closely. The coarse alignment can also leave a side a
    whole cartilage level off, where ICP stays: the fit is also started a level up and a level
    down (``_level``) and a start wins when it scores clearly better (``LEVEL_GAIN``; not tried
    when the unshifted fit scores so well that none could). The score is the share of the
    points that lie on the branch they name (``own``: each point's cartilage, where the sweep
    named it) when enough do, else how well the points and the template pair: the template has
    cartilages the sweep saw in part or not at all (1 and 6), so a side with its cartilages'
    lateral ends can pair better a level off. Unmoved when either holds too few points."""
    whole = np.concatenate(list(template.values()))
    if len(points) < 20 or len(whole) < 20:
        return points
    named = np.isin(own, list(template)) if own is not None else np.zeros(len(points), bool)

    def score(moved: np.ndarray) -> float:
        if named.sum() >= MIN_NAMED:
            return _agreement(moved[named], own[named], template)
        return _paired_share(moved, whole, max_mm)

    level = _level(template)
    best = _icp(points, whole, max_mm)
    best_score = score(best)
    for shift in (-level, level):
        if best_score + LEVEL_GAIN >= 1.0:  # no start can score clearly better
            break
        moved = _icp(points + shift, whole, max_mm)
        now = score(moved)
        if now > best_score + LEVEL_GAIN:
            best, best_score = moved, now
    return best


def observed_branches(
    template: dict[str, np.ndarray],
    points: np.ndarray,
    labels: np.ndarray,
    names: dict[int, str],
    p: PairingParams,
) -> dict[str, np.ndarray]:
    """Indices into ``points`` (P_us, labels ``left``/``right`` or branch names) per template
    branch (``template``: aligned points by branch name, ``L2`` ... ``R6``); each side is
    refined onto the template by ICP (pairs within ``p.refine_mm``) before it is paired."""
    out: dict[str, np.ndarray] = {}
    for side, side_name in SIDES.items():
        mine = {n: pts for n, pts in template.items() if n[:1] == side and n[1:].isdigit()}
        values = [
            v for v, n in names.items() if n == side_name or (n[:1] == side and n[1:].isdigit())
        ]
        on_side = np.flatnonzero(np.isin(labels, values))
        if not mine or not len(on_side):
            continue
        own = np.array([names.get(v, "") for v in labels[on_side]])
        near = refine_side(np.asarray(points[on_side], float), mine, p.refine_mm, own)
        parts = pieces(points[on_side], p.branch_eps_mm, p.min_branch_points)
        found = match(mine, parts, near, p.match_mm)
        found = _named(found, mine, near, list(own), p.match_mm)
        out.update({n: on_side[i] for n, i in found.items()})
    return out


def _named(
    found: dict[str, np.ndarray],
    template: dict[str, np.ndarray],
    points: np.ndarray,
    own: list[str],
    gate_mm: float,
) -> dict[str, np.ndarray]:
    """``found`` with every point that names a template branch (``own``: each point's label)
    on that branch instead, if it lies within ``gate_mm`` of it, and on none otherwise: the
    sweep's record of its lines' spaces outranks nearness."""
    own_arr = np.asarray(own)
    named = np.isin(own_arr, list(template))
    if not named.any():
        return found
    out = {n: i[~named[i]] for n, i in found.items()}
    for name in np.unique(own_arr[named]):
        idx = np.flatnonzero(own_arr == name)
        near = nearest_distances(points[idx], template[name]) <= gate_mm
        out[name] = np.union1d(out.get(name, np.array([], int)), idx[near])
    return {n: i for n, i in out.items() if len(i)}
