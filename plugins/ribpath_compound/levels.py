"""Which cartilage level each point of P_us lies at, from the intercostal spaces a sweep's
lateral lines followed.

A sonographer (or a robot's plan) scans lateral lines along named intercostal spaces, counted
from the sternal angle; a recording can say so per frame (``IntercostalSpace = 2-3``). In a
frame of the line along space k / k + 1, cartilage k lies cranial of the probe and k + 1
caudal. So a point of P_us caudal of line k and cranial of line k + 1 is cartilage k + 1; one
beyond the outermost line is named only within ``REACH`` line spacings of it (the cartilage
there sits about half a spacing out, the next one about one and a half; a point left unnamed
costs nothing where a misnamed one pulls the alignment a level). Each line judges a point
from its frame whose image plane passes nearest the point; a point no line judges, or whose
verdicts disagree, keeps its side alone. The spacing is measured between the lines' own
tracks.
"""

from __future__ import annotations

import itertools
import re

import numpy as np
from scipy.spatial import cKDTree

from ribpath import DataError
from ribpath.branches import pieces
from ribpath.scene import Sweep

FIELD = "IntercostalSpace"
SPACE = re.compile(r"^\s*(\d{1,2})\s*-\s*(\d{1,2})\s*$")
PLANE_MM = 3.0  # a frame judges a point at most this far off its image plane
ALONG_COS = 0.5  # a frame whose aperture is this far off cranio-caudal gives no verdict
REACH = 0.65  # an outer line names a point this many line spacings past it
MINOR = 0.35  # a level under this share of a piece's named points is a stray verdict
CHUNK = 512  # points judged at once (each against every frame of a line)


def line_frames(sweep: Sweep) -> dict[int, np.ndarray]:
    """Frame indices of each lateral line by the upper rib of its space (``"2-3"`` -> 2);
    empty when the recording names no space. A value that names no pair of adjacent ribs is
    refused, naming the frame."""
    values = sweep.frame_fields.get(FIELD)
    lines: dict[int, list[int]] = {}
    for i, text in enumerate(values or ()):
        if not text.strip():
            continue
        m = SPACE.match(text)
        if not m or int(m.group(2)) != int(m.group(1)) + 1 or int(m.group(1)) < 1:
            raise DataError(
                f"sweep: frame {i}: {FIELD} = {text!r} names no intercostal space (e.g. '2-3')"
            )
        lines.setdefault(int(m.group(1)), []).append(i)
    return {k: np.array(v) for k, v in sorted(lines.items())}


def _frames(poses: np.ndarray, width_mm: float) -> tuple[np.ndarray, ...]:
    """Transducer centres, aperture axes, beam axes and plane normals of frames."""
    centres = poses[:, :3, 3] + poses[:, :3, 0] * width_mm / 2
    return centres, poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2]


def cranial_axis(
    lines: dict[int, np.ndarray], centres: np.ndarray, fallback: np.ndarray
) -> np.ndarray:
    """Towards the head: from each line's track to the next line up, averaged; ``fallback``
    (from the set-up) when the recording names a single space."""
    total = np.zeros(3)
    keys = list(lines)
    for upper, lower in itertools.pairwise(keys):
        a, b = centres[lines[upper]], centres[lines[lower]]
        nearest = cKDTree(a).query(b)[1]
        total += (a[nearest] - b).mean(0) / (lower - upper)
    axis = total if np.linalg.norm(total) > 0 else np.asarray(fallback, float)
    return axis / np.linalg.norm(axis)


def line_spacing(lines: dict[int, np.ndarray], centres: np.ndarray, default: float) -> float:
    """The median distance from one line's track to the next one's, per space between them."""
    keys = list(lines)
    gaps = [
        np.median(cKDTree(centres[lines[a]]).query(centres[lines[b]])[0]) / (b - a)
        for a, b in itertools.pairwise(keys)
    ]
    return float(np.mean(gaps)) if gaps else default


def _verdicts(
    points: np.ndarray,
    centres: np.ndarray,
    aperture: np.ndarray,
    beam: np.ndarray,
    normal: np.ndarray,
    sign: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per point, from the line's frame whose image plane passes nearest it (in front of the
    probe): how far cranial of the probe it lies (mm, negative: caudal), and whether that
    plane passes within ``PLANE_MM``."""
    rel = points[:, None, :] - centres[None]  # (points, frames, 3)
    off = np.abs(np.einsum("pfk,fk->pf", rel, normal))
    off[np.einsum("pfk,fk->pf", rel, beam) < 0] = np.inf
    best = off.argmin(1)
    rows = np.arange(len(points))
    up = np.einsum("pk,pk->p", rel[rows, best], aperture[best]) * sign[best]
    return up, off[rows, best] <= PLANE_MM


def levels(
    points: np.ndarray, sweep: Sweep, poses: np.ndarray, cranial_hint: np.ndarray
) -> np.ndarray:
    """The cartilage number of each point (0 where unknown), from ``sweep``'s named lines
    (``poses``: the frames' poses as compounded, e.g. shifted in time)."""
    out = np.zeros(len(points), int)
    lines = line_frames(sweep)
    if not lines or not len(points):
        return out
    width = sweep.frames.shape[2] * sweep.spacing[0]
    centres, aperture, beam, normal = _frames(poses, width)
    cranial = cranial_axis(lines, centres, cranial_hint)
    reach = REACH * line_spacing(lines, centres, width / 2)
    lo = np.full(len(points), -1)  # at least this level
    hi = np.full(len(points), 99)  # at most this level
    near_lo = np.full(len(points), np.inf)  # how far below the lowest line it is below
    near_hi = np.full(len(points), np.inf)  # how far above the highest line it is above
    for k, idx in lines.items():
        idx = idx[np.abs(aperture[idx] @ cranial) >= ALONG_COS]
        for part in range(0, len(points), CHUNK) if len(idx) else ():
            rows = slice(part, part + CHUNK)
            up, judged = _verdicts(
                points[rows],
                centres[idx],
                aperture[idx],
                beam[idx],
                normal[idx],
                np.sign(aperture[idx] @ cranial),
            )
            above, below = judged & (up > 0), judged & (up <= 0)
            hi[rows] = np.where(above & (k < hi[rows]), k, hi[rows])
            near_hi[rows] = np.where(above & (k == hi[rows]), up, near_hi[rows])
            lo[rows] = np.where(below & (k + 1 > lo[rows]), k + 1, lo[rows])
            near_lo[rows] = np.where(below & (k + 1 == lo[rows]), -up, near_lo[rows])
    between = (lo >= 0) & (hi < 99) & (lo == hi)
    only_above = (lo < 0) & (hi < 99) & (near_hi <= reach)
    only_below = (lo >= 0) & (hi == 99) & (near_lo <= reach)
    out[between] = lo[between]
    out[only_above] = hi[only_above]
    out[only_below] = lo[only_below]
    return out


def by_piece(points: np.ndarray, level: np.ndarray, eps_mm: float) -> np.ndarray:
    """``level`` with each connected piece's stray verdicts (a level under ``MINOR`` of the
    piece's named points) set to the piece's main level: a line that runs close to a
    cartilage sees part of its cross-section on the wrong side of the probe."""
    out = level.copy()
    for piece in pieces(points, eps_mm, 1):
        named = piece[level[piece] > 0]
        if not len(named):
            continue
        values, counts = np.unique(level[named], return_counts=True)
        stray = np.isin(level[named], values[counts < MINOR * len(named)])
        out[named[stray]] = values[np.argmax(counts)]
    return out
