"""Each costal arch's own rigid fit after the whole-chest alignment, and the map that blends them.

One rigid motion for the whole chest leaves each arch a few millimetres off wherever the
patient's two arches sit differently from the template's (a wider or more open costal angle,
one side raised): on phantom cohorts the best rigid fit of the whole chest lies 4.7-7.5 mm
from the true waypoints, that of each side alone 3.0-3.9. So each side (its cartilages and the
sternum beside them, which both share) is refitted by ICP from the whole-chest fit, the
patient's side onto the template's, each point paired only within its part as in the
alignment, so a side cannot slide a cartilage level. Across the template's symmetry plane the
two motions blend smoothly (a tanh of the distance to the plane over ``blend_mm``), and the
sternum, which both fits share, moves with their mean. A side whose sweep points mostly find
no template partner at the whole-chest fit keeps that fit (on phantom sweeps, full or
partial, 78-100 % find one; on a real sweep of a spine phantom, which shows no cartilage, one
side's few stray pairs pulled its refit 57 mm).

Holding each side's fit to the whole-chest one (every pair's goal pulled back towards the
point's start) was tried on development cohorts 26 and 4 and partial seeds 40-49: a hold of
0.25 gave 5.21 mm at the waypoints on the full sweeps where a free fit gives 4.51, and both
5.7 on the partial ones, so each side is fitted freely.
"""

from __future__ import annotations

import numpy as np

from ribpath.geometry import kabsch
from ribpath_align.symmetry import FIT_POINTS, STERNUM, Partners, side_of

MIN_SIDE_POINTS = 30  # a side seen by fewer points than this keeps the whole-chest fit
MIN_SUPPORT = 0.5  # ... as does one whose sweep points mostly lie beyond the first gate


def apply(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``pts`` (N x 3) moved by the 4 x 4 map ``m``."""
    return pts @ m[:3, :3].T + m[:3, 3]


def part_icp(
    moving: np.ndarray,
    moving_parts: np.ndarray,
    partners: Partners,
    gates: tuple[float, ...],
    iterations: int,
) -> np.ndarray:
    """Rigid ICP of ``moving`` onto the points of ``partners``, pairs within each gate in turn
    and under their parts: the 4 x 4 map of ``moving``, identity where nothing pairs."""
    every = max(1, len(moving) // FIT_POINTS)
    src, parts = moving[::every], np.asarray(moving_parts)[::every]
    m = np.eye(4)
    for gate in gates:
        for _ in range(iterations):
            dist, idx = partners.query(apply(m, src), parts, gate)
            ok = np.isfinite(dist)
            if ok.sum() < 3:
                break
            new = kabsch(src[ok], partners.points[idx[ok]])
            settled = np.abs(new - m).max() < 1e-6
            m = new
            if settled:
                break
    return m


def side_fits(
    template: np.ndarray,
    template_parts: np.ndarray,
    patient: np.ndarray,
    patient_parts: np.ndarray,
    gates: tuple[float, ...],
    iterations: int,
) -> tuple[dict[int, np.ndarray], dict[int, float]] | None:
    """Each side's correction of the aligned ``template`` (+1 left, -1 right: a 4 x 4 map in
    the patient's frame), or None where either cloud shows a side by too few named points;
    with each side's support, the share of its sweep points paired within the first gate at
    the whole-chest fit. A side the whole-chest fit does not already explain (support under
    ``MIN_SUPPORT``: a sweep that saw no cartilage there) keeps that fit: a few stray pairs
    would pull it anywhere."""
    sa, sb = side_of(template_parts), side_of(patient_parts)
    out, support = {}, {}
    for side in (1, -1):
        ka, kb = sa == side, sb == side
        if ka.sum() < MIN_SIDE_POINTS or kb.sum() < MIN_SIDE_POINTS:
            return None
        ka |= np.asarray(template_parts) == STERNUM
        kb |= np.asarray(patient_parts) == STERNUM
        src, parts = patient[kb], patient_parts[kb]
        partners = Partners(template[ka], template_parts[ka])
        support[side] = partners.share(src, parts, gates[0])
        out[side] = np.eye(4)
        if support[side] >= MIN_SUPPORT:
            fit = part_icp(src, parts, partners, gates, iterations)
            out[side] = np.linalg.inv(fit)
    return out, support


class Blend:
    """The template -> patient map of two rigid motions, ``left`` and ``right`` (4 x 4), that
    blend across the plane ``normal . x = offset`` (template frame, normal towards the left):
    a point's weight on ``left`` is 0.5 (1 + tanh(d / blend_mm)), d its distance past the
    plane."""

    def __init__(
        self,
        left: np.ndarray,
        right: np.ndarray,
        normal: np.ndarray,
        offset: float,
        blend_mm: float,
    ) -> None:
        self.left, self.right = np.asarray(left, float), np.asarray(right, float)
        self.normal, self.offset, self.blend_mm = np.asarray(normal, float), offset, blend_mm

    def __call__(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float)
        w = 0.5 * (1.0 + np.tanh((pts @ self.normal - self.offset) / self.blend_mm))[:, None]
        return w * apply(self.left, pts) + (1.0 - w) * apply(self.right, pts)

    def native(self) -> dict[str, np.ndarray]:
        """What reproduces the map exactly, for the transform's ``native`` record."""
        return {
            "left": self.left,
            "right": self.right,
            "plane": np.array([*self.normal, self.offset]),
            "blend_mm": np.array(self.blend_mm),
        }
