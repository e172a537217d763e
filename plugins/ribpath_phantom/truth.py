"""Exact ground truth of a phantom: cartilage surfaces with anatomical coordinates, waypoints.

Every surface point is made from (structure, fraction along, angle around) on a grid that is the
same for every subject, so row ``i`` of one subject's surface corresponds to row ``i`` of any
other's: registrations can be scored on the whole surface, not only at the waypoints.
"""

from __future__ import annotations

import numpy as np
import pyvista as pv

from ribpath.scene import Path, Waypoint, labelled_points

from .anatomy import ROI_RIBS, SIDES, Anatomy
from .tubes import Tube

# Surface grid per structure: samples along (by cartilage) and around.
ALONG = {2: 40, 3: 50, 4: 60, 5: 75}
AROUND = 36
STERNUM_GRID = (120, 48)
# Waypoints per intercostal space (paper, section V-D): 2, 3 and 4 between cartilages 2-3, 3-4, 4-5.
SPACES = {(2, 3): 2, (3, 4): 3, (4, 5): 4}


def surface_names() -> dict[int, str]:
    names = {}
    for i, (side, k) in enumerate((s, k) for s in SIDES for k in ROI_RIBS):
        names[i + 1] = f"{side}{k}"
    names[len(names) + 1] = "sternum"
    return names


def tube_grid(tube: Tube, along: int, around: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface points, fractions and angles on a regular (along x around) grid."""
    f = (np.arange(along) + 0.5) / along
    a = np.arange(around) * (2 * np.pi / around)
    ff, aa = np.meshgrid(f, a, indexing="ij")
    return tube.surface(ff.reshape(-1), aa.reshape(-1)), ff.reshape(-1), aa.reshape(-1)


def grid_faces(along: int, around: int, offset: int) -> np.ndarray:
    """Triangles of a tube grid (closed around, open along), as a VTK faces array."""
    i, j = np.meshgrid(np.arange(along - 1), np.arange(around), indexing="ij")
    a = offset + i * around + j
    b = offset + i * around + (j + 1) % around
    c, d = a + around, b + around
    tri = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)]).reshape(-1, 3)
    return np.column_stack([np.full(len(tri), 3), tri]).reshape(-1)


def _place(anatomy: Anatomy, points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    moved = anatomy.deformation.forward(points)
    return moved @ pose[:3, :3].T + pose[:3, 3]


def cartilage_surface(anatomy: Anatomy, pose: np.ndarray) -> pv.PolyData:
    """Surfaces of cartilages 2-5 on both sides and the sternum, deformed and posed.

    Point arrays: ``label`` (names L2..R5, sternum), ``fraction`` (0 at the sternal end of a
    cartilage, 0 at the top of the sternum) and ``angle`` (radians around the cross-section).
    """
    names = surface_names()
    pts, labels, fractions, angles, faces = [], [], [], [], []
    offset = 0
    for value, name in names.items():
        if name == "sternum":
            tube, (along, around) = anatomy.tubes["sternum"], STERNUM_GRID
        else:
            tube = anatomy.tubes[f"cartilage_{name}"]
            along, around = ALONG[int(name[1:])], AROUND
        p, f, a = tube_grid(tube, along, around)
        pts.append(p)
        labels.append(np.full(len(p), value))
        fractions.append(f)
        angles.append(a)
        faces.append(grid_faces(along, around, offset))
        offset += len(p)
    poly = labelled_points(
        _place(anatomy, np.concatenate(pts), pose), np.concatenate(labels), names
    )
    poly.faces = np.concatenate(faces)
    poly.point_data["fraction"] = np.concatenate(fractions)
    poly.point_data["angle"] = np.concatenate(angles)
    return poly


def visible_start(anatomy: Anatomy, tube: Tube) -> float:
    """Fraction at which a cartilage leaves the sternum (its sternal end sits in a notch)."""
    f = np.linspace(0, 1, 401)
    outside = anatomy.tubes["sternum"].locate(tube.at(f)[0])[0] > 0
    return float(f[np.argmax(outside)]) if outside.any() else 0.0


def front_centroids(
    anatomy: Anatomy, tube: Tube, n: int, pose: np.ndarray, facing_deg: float = 60.0
) -> tuple[np.ndarray, np.ndarray]:
    """Centroids of the front face of ``n`` equal pieces of a cartilage's visible length (from
    the sternum's edge outwards), deformed and posed, and the pieces' centre fractions. The
    front face is the surface whose outward direction lies within ``facing_deg`` of the body's
    anterior (-y): the part a probe on the chest sees, which P_ct and P_us hold."""
    start = visible_start(anatomy, tube)
    edges = start + (1 - start) * np.arange(n + 1) / n
    out = []
    for j in range(n):
        f = np.linspace(edges[j], edges[j + 1], 24)
        a = np.arange(72) * (2 * np.pi / 72)
        ff, aa = (x.reshape(-1) for x in np.meshgrid(f, a, indexing="ij"))
        pts = tube.surface(ff, aa)
        outward = _unit(pts - tube.at(ff)[0])
        front = outward @ np.array([0.0, -1.0, 0.0]) >= np.cos(np.radians(facing_deg))
        out.append(_place(anatomy, pts[front], pose).mean(axis=0))
    return np.array(out), (edges[:-1] + edges[1:]) / 2


def waypoints(anatomy: Anatomy, pose: np.ndarray) -> Path:
    """The 18 ground-truth waypoints by the paper's protocol (section V-D) on the cartilages'
    front faces: each bounding cartilage's visible length is cut into ``n`` equal pieces from
    the sternum, and waypoint ``j`` is the midpoint of the two cartilages' front-face centroids
    of their ``j``-th pieces, where a k-means of each cartilage's cloud puts its centroids.

    ``direction`` is the probe beam (into the body); ``attrs["aperture"]`` the direction along
    the space (the mean tangent of the two cartilages, pointing away from the sternum).
    """
    out = []
    r = pose[:3, :3]
    for side in SIDES:
        for (upper, lower), n in SPACES.items():
            a = anatomy.tubes[f"cartilage_{side}{upper}"]
            b = anatomy.tubes[f"cartilage_{side}{lower}"]
            ca, fa = front_centroids(anatomy, a, n, pose)
            cb, fb = front_centroids(anatomy, b, n, pose)
            mid = (ca + cb) / 2
            beam = _unit(-(a.at(fa)[1] + b.at(fb)[1]) @ r.T)
            ahead = _place(anatomy, (a.at(fa + 0.02)[0] + b.at(fb + 0.02)[0]) / 2, pose)
            behind = _place(anatomy, (a.at(fa - 0.02)[0] + b.at(fb - 0.02)[0]) / 2, pose)
            f = (fa + fb) / 2
            along = ahead - behind
            along = _unit(along - np.sum(along * beam, axis=1, keepdims=True) * beam)
            for j in range(n):
                out.append(
                    Waypoint(
                        id=f"{side}{upper}{lower}-{j + 1}",
                        position=mid[j],
                        side=side,
                        space=f"{upper}-{lower}",
                        direction=beam[j],
                        attrs={"fraction": float(f[j]), "aperture": along[j].round(6).tolist()},
                    )
                )
    return Path(out)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def structure_meshes(anatomy: Anatomy, pose: np.ndarray, step_mm: float = 2.0) -> dict:
    """Triangle meshes of every tube (bones and cartilages), deformed and posed, for renders."""
    out = {}
    for name, tube in anatomy.tubes.items():
        along, around = max(2, int(tube.length / step_mm)), 24
        p, _, _ = tube_grid(tube, along, around)
        out[name] = pv.PolyData(_place(anatomy, p, pose), grid_faces(along, around, 0))
    return out
