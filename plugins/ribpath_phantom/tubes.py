"""Swept tubes: a centreline with a moving frame and a super-elliptic cross-section.

Ribs, costal cartilages, the sternum and the spine are all tubes. A tube answers two questions
the phantom needs: where is its surface at anatomical coordinates (fraction along, angle around),
and how far inside or outside is a given point (for voxelising the CT and labelling images).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree


def resample_by_length(points: np.ndarray, step: float) -> np.ndarray:
    """Resample a polyline to (almost) equal arc-length steps of at most ``step`` mm."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(s[-1] / step)) + 1)
    target = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(target, s, points[:, i]) for i in range(3)], axis=1)


@dataclass(eq=False)
class Tube:
    """One swept tube in the body frame (mm).

    ``centre`` are dense centreline samples; ``normal`` points out of the body at each sample
    (the cross-section's "thickness" axis), ``binormal`` is the "height" axis. ``half_height``
    and ``half_thickness`` are the semi-axes per sample; ``exponent`` 2 is an ellipse, larger
    values a rounded rectangle. ``cortical_mm`` > 0 makes a bone with a cortical shell.
    """

    name: str
    label: int
    centre: np.ndarray
    normal: np.ndarray
    binormal: np.ndarray
    tangent: np.ndarray
    half_height: np.ndarray
    half_thickness: np.ndarray
    exponent: float = 2.0
    cortical_mm: float = 0.0

    @classmethod
    def sweep(
        cls,
        name: str,
        label: int,
        centre: np.ndarray,
        outward: np.ndarray,
        half_height: np.ndarray | float,
        half_thickness: np.ndarray | float,
        **kwargs: float,
    ) -> Tube:
        """Build the moving frame from the centreline and an approximate outward direction."""
        tangent = np.gradient(centre, axis=0)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        normal = outward - np.sum(outward * tangent, axis=1, keepdims=True) * tangent
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        binormal = np.cross(tangent, normal)
        flip = binormal[:, 2] < 0  # "height" points superior (or left, for a vertical tube)
        binormal[flip] *= -1
        n = len(centre)
        return cls(
            name,
            label,
            centre,
            normal,
            binormal,
            tangent,
            np.broadcast_to(np.asarray(half_height, float), (n,)).copy(),
            np.broadcast_to(np.asarray(half_thickness, float), (n,)).copy(),
            **kwargs,
        )

    @cached_property
    def arclength(self) -> np.ndarray:
        seg = np.linalg.norm(np.diff(self.centre, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        return float(self.arclength[-1])

    @property
    def max_radius(self) -> float:
        return float(max(self.half_height.max(), self.half_thickness.max()))

    def at(self, fraction: np.ndarray) -> tuple[np.ndarray, ...]:
        """Centre, normal, binormal, half height, half thickness at arc-length fractions."""
        s = self.arclength
        t = np.clip(np.asarray(fraction, float), 0, 1) * s[-1]
        cols = [
            np.interp(t, s, a[:, i])
            for a in (self.centre, self.normal, self.binormal)
            for i in range(3)
        ]
        c = np.stack(cols[0:3], -1)
        nrm = np.stack(cols[3:6], -1)
        bin_ = np.stack(cols[6:9], -1)
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        bin_ /= np.linalg.norm(bin_, axis=-1, keepdims=True)
        return c, nrm, bin_, np.interp(t, s, self.half_height), np.interp(t, s, self.half_thickness)

    def surface(self, fraction: np.ndarray, angle: np.ndarray) -> np.ndarray:
        """Surface points at (fraction along, angle around) pairs; angle 0 is the top edge
        (``binormal``), pi/2 the outer face (``normal``)."""
        c, nrm, bin_, a, b = self.at(fraction)
        e = 2.0 / self.exponent
        ca, sa = np.cos(angle), np.sin(angle)
        u = a * np.sign(ca) * np.abs(ca) ** e
        v = b * np.sign(sa) * np.abs(sa) ** e
        return c + u[..., None] * bin_ + v[..., None] * nrm

    @cached_property
    def tree(self) -> cKDTree:
        return cKDTree(self.centre)

    def locate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distance to the surface (negative inside, along the cross-section ray),
        the fraction along and the angle around, for each point; +inf where far away."""
        pts = np.asarray(points, float)
        bound = self.max_radius + 3.0
        workers = -1 if len(pts) > 200_000 else 1
        dist, idx = self.tree.query(pts, distance_upper_bound=bound, workers=workers)
        signed = np.full(len(pts), np.inf)
        fraction = np.zeros(len(pts))
        angle = np.zeros(len(pts))
        near = np.isfinite(dist)
        if not near.any():
            return signed, fraction, angle
        i = idx[near]
        d = pts[near] - self.centre[i]
        along = np.sum(d * self.tangent[i], axis=1)
        u = np.sum(d * self.binormal[i], axis=1)
        v = np.sum(d * self.normal[i], axis=1)
        a, b = self.half_height[i], self.half_thickness[i]
        p = self.exponent
        rho = (np.abs(u / a) ** p + np.abs(v / b) ** p) ** (1.0 / p)
        radial = np.hypot(u, v)
        to_boundary = np.where(rho > 1e-9, radial / np.maximum(rho, 1e-9), np.minimum(a, b))
        e = (rho - 1.0) * to_boundary
        # the flat end caps: signed distance to the planes through the first and last samples
        half = (
            0.5 * np.linalg.norm(self.centre[1] - self.centre[0]) if len(self.centre) > 1 else 0.5
        )
        s_i = self.arclength[i]
        e = np.maximum(e, -(s_i + along + half))
        e = np.maximum(e, -(self.length - s_i - along + half))
        signed[near] = e
        fraction[near] = self.arclength[i] / max(self.length, 1e-9)
        angle[near] = np.arctan2(v / b, u / a)
        return signed, fraction, angle

    @cached_property
    def chunk_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding boxes (lower, upper: two K x 3 arrays) of runs of 40 centreline samples,
        grown by the section's radius: where a point can be inside the tube."""
        r = self.max_radius + 2.0
        runs = [self.centre[i : i + 41] for i in range(0, len(self.centre), 40)]
        return np.array([c.min(0) - r for c in runs]), np.array([c.max(0) + r for c in runs])
