"""Intercostal path planning on a labelled cartilage cloud (paper section V-D).

Each cartilage bounding a space is split by k-means into as many clusters as the space has
waypoints; the centroids, ordered from the sternal end, are paired with those of the other
bounding cartilage, and the midpoints of the pairs are the waypoints.
"""

from __future__ import annotations

import itertools

import numpy as np
from sklearn.cluster import KMeans

from ribpath.scene import Path, Waypoint


def ordered_centroids(points: np.ndarray, n: int, midline: np.ndarray, seed: int) -> np.ndarray:
    """``n`` k-means centroids of one cartilage, from its sternal end outwards."""
    if len(points) < 3 * n:
        raise ValueError(f"has {len(points)} points, too few for {n} clusters")
    km = KMeans(n_clusters=n, n_init=10, random_state=seed).fit(points)
    centre = points.mean(axis=0)
    axis = np.linalg.svd(points - centre, full_matrices=False)[2][0]
    if axis @ (centre - midline) < 0:  # point the axis away from the body's midline
        axis = -axis
    c = km.cluster_centers_
    return c[np.argsort((c - centre) @ axis)]


def tangents(centroids: np.ndarray, cloud: np.ndarray, midline: np.ndarray) -> np.ndarray:
    """Unit directions along a cartilage at its ordered centroids, pointing away from the
    sternum (central differences; the principal axis when there is one centroid)."""
    if len(centroids) == 1:
        axis = np.linalg.svd(cloud - cloud.mean(0), full_matrices=False)[2][0]
        t = axis[None] * np.sign(axis @ (cloud.mean(0) - midline))
    else:
        t = np.gradient(centroids, axis=0)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def spaces_in_view(
    names: set[str], spaces: dict[str, int], waypoints: int
) -> dict[str, dict[str, int]]:
    """The spaces to plan on each side: those of ``spaces`` whose two cartilages are both in
    view; on a side that has none of them (a partial template, e.g. a CT of the costal
    margin only), every space between two consecutive cartilages in view, ``waypoints``
    each."""
    out: dict[str, dict[str, int]] = {}
    for side in ("L", "R"):
        asked = {k: n for k, n in spaces.items() if {f"{side}{c}" for c in k.split("-")} <= names}
        if not asked:
            seen = sorted(int(n[1:]) for n in names if n[:1] == side and n[1:].isdigit())
            asked = {f"{a}-{b}": waypoints for a, b in itertools.pairwise(seen) if b == a + 1}
        if asked:
            out[side] = asked
    if not out:
        raise ValueError(
            "no intercostal space in view: a space needs two consecutive cartilages on one "
            f"side (cartilages: {', '.join(sorted(names)) or 'none'})"
        )
    return out


def plan(
    points: np.ndarray,
    labels: np.ndarray,
    names: dict[int, str],
    spaces: dict[str, int],
    posterior: np.ndarray,
    seed: int,
    waypoints: int = 3,
) -> Path:
    """The waypoints of every space in view on both sides, as one path: each side visited
    space by space, alternating medial-to-lateral and back, so the robot never doubles back."""
    value_of = {name: value for value, name in names.items()}
    midline = points.mean(axis=0)
    posterior = np.asarray(posterior, float) / np.linalg.norm(posterior)
    out = []
    for side, side_spaces in spaces_in_view(set(value_of), spaces, waypoints).items():
        for row, (space, n) in enumerate(side_spaces.items()):
            upper, lower = space.split("-")
            centroids, along = [], []
            for name in (f"{side}{upper}", f"{side}{lower}"):
                cloud = points[labels == value_of[name]]
                try:
                    c = ordered_centroids(cloud, n, midline, seed)
                except ValueError as exc:
                    raise ValueError(f"cartilage {name} {exc}") from None
                centroids.append(c)
                along.append(tangents(c, cloud, midline))
            a, b = centroids
            mid = (a + b) / 2
            u = along[0] + along[1]
            beam = np.cross(u, b - a)
            beam *= np.sign(beam @ posterior)[:, None]
            beam /= np.linalg.norm(beam, axis=1, keepdims=True)
            u -= np.sum(u * beam, axis=1, keepdims=True) * beam
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            order = range(n) if row % 2 == 0 else range(n - 1, -1, -1)
            for j in order:
                out.append(
                    Waypoint(
                        id=f"{side}{upper}{lower}-{j + 1}",
                        position=mid[j],
                        side=side,
                        space=space,
                        direction=beam[j],
                        attrs={
                            "aperture": u[j].round(6).tolist(),
                            "span_mm": round(float(np.linalg.norm(b[j] - a[j])), 3),
                        },
                    )
                )
    return Path(out)
