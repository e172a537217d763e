"""The code behind ribpath_align's methods (imported when one runs)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ribpath.branches import SIDES
from ribpath.geometry import check_cloud, field_bounds, pca_frame
from ribpath.scene import DisplacementFieldTransform, LinearTransform, label_names
from ribpath_align import AlignParams
from ribpath_align.sides import Blend, apply, side_fits
from ribpath_align.symmetry import (
    STERNUM,
    Partners,
    mirror_plane,
    part_code,
    planar_icp,
    side_of,
    symmetry_frame,
)


def _comparable(
    poly: Any, branches: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The points both kinds of cloud show, and the centroid of each named part.

    A CT cloud holds the whole sternum, a sweep only the stretch beside the cartilages it
    crossed; so the sternum is cut to the cartilages' cranio-caudal extent (their second
    principal axis) before it weighs on the PCA frame. Branch labels (L2..R5) also count
    towards their side (``left``/``right``), which is all a compounded cloud can name; branches
    numbered outside ``branches`` are left out, unless they are all the cloud has (a template
    of the costal margin alone). Also each kept point's part (+1 left, -1 right, ``STERNUM``,
    0 unnamed; a side's cartilage level where the name tells it: ``part_code``), within which
    it seeks partners.
    """
    pts = np.asarray(poly.points, float)
    if "label" not in poly.point_data or "label_names" not in poly.field_data:
        return pts, np.zeros(len(pts), int), {}
    labels = np.asarray(poly.point_data["label"])
    names = label_names(poly)
    sternum = np.isin(labels, [v for v, n in names.items() if n == "sternum"])
    other = [v for v, n in names.items() if n[1:].isdigit() and int(n[1:]) not in branches]
    keep = ~np.isin(labels, other)
    if (keep & ~sternum).sum() < 10:  # a partial template (the costal margin only): use all
        keep = np.ones(len(pts), bool)
    if sternum.any() and (~sternum).sum() >= 10:
        _, axes, _ = pca_frame(pts[~sternum])
        along = pts @ axes[1]
        lo, hi = along[~sternum].min(), along[~sternum].max()
        keep &= ~sternum | ((along >= lo) & (along <= hi))
    groups: dict[str, np.ndarray] = {}
    parts = np.where(sternum, STERNUM, 0)
    for value, name in names.items():
        groups.setdefault(name, np.zeros(len(pts), bool))[labels == value] = True
        side = SIDES.get(name[:1]) if name[1:].isdigit() else None
        side = side or (name if name in ("left", "right") else None)
        if side:
            groups.setdefault(side, np.zeros(len(pts), bool))[labels == value] = True
            level = int(name[1:]) if name[1:].isdigit() else 0
            parts[labels == value] = part_code(1 if side == "left" else -1, level)
    centroids = {
        name: np.median(pts[mask & keep], axis=0)
        for name, mask in groups.items()
        if (mask & keep).sum() >= 10
    }
    return pts[keep], parts[keep], centroids


# starts refined past the coarse stage (on development cohort 4, three gave 5.43 mm where
# refining every start gave 5.34; six give 5.34)
REFINED = 6


def _thin(points: np.ndarray, count: int) -> np.ndarray:
    step = max(1, len(points) // count)
    return points[::step]


def _frame_maps() -> list[np.ndarray]:
    """The proper signed permutations that keep the first axis (the symmetry plane's normal)
    first: every way one symmetry frame can map onto another whose in-plane axes may have
    swapped or flipped (eight in all)."""
    maps = []
    for order in ((0, 1, 2), (0, 2, 1)):
        for signs in np.array(np.meshgrid([1, -1], [1, -1], [1, -1])).T.reshape(-1, 3):
            m = np.eye(4)
            m[:3, :3] = np.diag(signs.astype(float))[list(order)]
            if np.linalg.det(m) > 0:
                maps.append(m)
    return maps


def _side_sense(poly_groups: dict[str, np.ndarray]) -> np.ndarray | None:
    """From the right side's centroid to the left's, when the cloud names both."""
    if "left" in poly_groups and "right" in poly_groups:
        return poly_groups["left"] - poly_groups["right"]
    return None


def _own_frames(
    points: np.ndarray, sides: np.ndarray, groups: dict[str, np.ndarray], gate: float
) -> list[tuple[np.ndarray, float]]:
    """A cloud's symmetry frames (own -> world, 4 x 4), each with how symmetric the cloud is
    about it. The plane is sought from six normals 30 degrees apart in the plane of the two
    widest principal axes (and, when the cloud names its sides, from right to left, the normal
    then pointing left): a chest seen about as tall as wide has no telling principal axis. A
    cloud that names its sides has one frame, the most symmetric; an unnamed one keeps the
    two most symmetric, since such a chest can mirror nearly as well top to bottom."""
    _, axes, _ = pca_frame(points)
    sense = _side_sense(groups)
    turns = np.radians(np.arange(0, 180, 30))
    guesses = [np.cos(t) * axes[0] + np.sin(t) * axes[1] for t in turns]
    guesses += [sense] if sense is not None else []
    sides = side_of(sides)  # the sternum mirrors onto itself
    planes = sorted((mirror_plane(points, sides, g, gate) for g in guesses), key=lambda q: -q[2])
    if sense is not None:
        normal, offset, share = planes[0]
        if normal @ sense < 0:
            normal, offset = -normal, -offset
        planes = [(normal, offset, share)]
    distinct = [planes[0]]
    for plane in planes[1:]:  # starts that converged to a plane already kept add nothing
        if len(distinct) < 2 and all(
            abs(plane[0] @ q[0]) < np.cos(np.radians(10)) for q in distinct
        ):
            distinct.append(plane)
    return [(symmetry_frame(points, n, d, axes[1]), share) for n, d, share in distinct]


def _plane(frame: np.ndarray) -> list[float]:
    """A symmetry frame's plane as [nx, ny, nz, d] (n . x = d)."""
    return [*map(float, frame[:3, 0]), float(frame[:3, 0] @ frame[:3, 3])]


def run_align(inputs: Mapping[str, Any], p: AlignParams) -> dict[str, Any]:
    """The transform that lands the template cloud on the patient cloud: the whole-chest rigid
    fit, or, where both clouds name their sides, each arch's own fit from it, blended."""
    moving_poly, fixed_poly = inputs["moving"], inputs["fixed"]
    check_cloud(np.asarray(moving_poly.points, float), "moving", 10)
    check_cloud(np.asarray(fixed_poly.points, float), "fixed", 10)
    moving, parts_a, ga = _comparable(moving_poly, p.branches)
    fixed, parts_b, gb = _comparable(fixed_poly, p.branches)
    a, b = _thin(moving, p.max_points), _thin(fixed, p.max_points)
    parts_a, parts_b = _thin(parts_a, p.max_points), _thin(parts_b, p.max_points)
    frames_a = _own_frames(a, parts_a, ga, p.gate_mm)
    frames_b = _own_frames(b, parts_b, gb, p.gate_mm)
    partners = Partners(b, parts_b)

    def refine(
        hypothesis: tuple, start: np.ndarray, gates: tuple[float, ...]
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """A hypothesis (the two clouds' frames and a map between them) refined by the planar
        ICP of the patient's points onto the template from ``start``, one stage per gate, each
        point paired within its part: its score (the share of moved template points with a
        partner of their part within ``gate_mm``), the map and the fit reached (to go on
        from)."""
        wa, wb, frame = hypothesis
        a_own, b_own = apply(np.linalg.inv(wa), a), apply(np.linalg.inv(wb), b)
        fitted, fixed_own = start, apply(frame, a_own)
        for gate in gates:
            fitted = planar_icp(b_own, fixed_own, fitted, gate, p.icp_iterations, parts_b, parts_a)
        m = wb @ np.linalg.inv(fitted) @ frame @ np.linalg.inv(wa)
        return partners.share(apply(m, a), parts_a, p.gate_mm), m, fitted

    hypotheses = [
        (wa, wb, frame) for wa, _ in frames_a for wb, _ in frames_b for frame in _frame_maps()
    ]
    coarse, fine = (3 * p.gate_mm,), (p.gate_mm, p.gate_mm / 2)
    # every start gets the coarse stage; only the most promising go on to the fine ones
    rough = [(refine(h, np.eye(4), coarse), i) for i, h in enumerate(hypotheses)]
    k = max(range(len(rough)), key=lambda i: rough[i][0][0])
    # the best orientation also starts shifted, across the symmetry plane and along the widest
    # spread within it (the frame's first two axes): a cartilage cloud repeats every level, so
    # ICP started half a level off can settle one level off
    shifts = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
    for du, dv in shifts if p.shift_mm else ():
        start = np.eye(4)
        start[:3, 3] = p.shift_mm * np.array([du, dv, 0.0])
        rough.append((refine(hypotheses[k], start, coarse), k))
    rough.sort(key=lambda r: -r[0][0])
    fits = [(refine(hypotheses[i], fit[2], fine), i) for fit, i in rough[:REFINED]]
    best, k = max(fits, key=lambda f: f[0][0])
    transform: LinearTransform | DisplacementFieldTransform = LinearTransform(best[1])
    moved = apply(best[1], a)
    found = p.per_side and side_fits(moved, parts_a, b, parts_b, fine, p.icp_iterations)
    shifts_mm, coverage, support = {}, {}, {}
    if found:
        sides, held = found
        wa = hypotheses[k][0]  # the template's frame: its first axis points left
        normal = wa[:3, 0]
        blend = Blend(
            sides[1] @ best[1], sides[-1] @ best[1], normal, normal @ wa[:3, 3], p.blend_mm
        )
        transform = DisplacementFieldTransform.from_function(
            blend, *field_bounds(np.asarray(moving_poly.points, float)), p.grid_mm, blend.native()
        )
        seen = partners.query(moved, parts_a, p.gate_mm)[0] < np.inf
        for side, name in ((1, "left"), (-1, "right")):
            own = side_of(parts_a) == side
            pts = moved[own]
            shifts_mm[name] = float(np.linalg.norm(apply(sides[side], pts) - pts, axis=1).mean())
            coverage[name] = float(seen[own].mean())
            support[name] = float(held[side])
    return {
        "transform": transform,
        "diagnostics": {
            # how far each side's own fit moved its cartilages from the whole-chest fit (mm)
            "side_shift_mm": shifts_mm,
            # the share of each side's template points with a patient partner within gate_mm
            "side_coverage": coverage,
            # the share of each side's sweep points paired within gate_mm at the whole-chest
            # fit (under 0.5: that side kept the whole-chest fit)
            "side_support": support,
            "score": best[0],
            "hypotheses": len(hypotheses),
            "shifted_starts": len(rough) - len(hypotheses),
            "template_symmetry": frames_a[0][1],
            "patient_symmetry": frames_b[0][1],
            # the planes of the winning hypothesis: unit normal and offset (n . x = d, mm)
            "template_plane": _plane(hypotheses[k][0]),
            "patient_plane": _plane(hypotheses[k][1]),
        },
    }
