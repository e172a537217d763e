"""The acoustic-window check: does a probe placed at a waypoint look between the bones?

A linear probe of ``aperture_mm`` (along the intercostal space) by ``elevation_mm`` sends its
beam along the waypoint's ``direction``. The aperture is cut into ``elements`` lines; a line is
shadowed when any bone or cartilage point lies within the elevation slab around it, within
``depth_mm`` of the waypoint along the beam. A waypoint is in the window when the probe's
centre line is clear and no more than ``max_shadow`` of the aperture is shadowed (an aperture
end over the sternum beside a medial waypoint shadows up to a third of it). The clearance is
the gap between the beam slab and the nearest bone under the aperture's central half.

A clear beam is only a window when bone brackets it: bone under the aperture on both sides of
the beam slab, within ``bracket_mm`` of it. A clear beam with nothing on one side is *unknown*
(no bone support in reach), never "in the window": a registration far off the patient sees no
bone at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

# a point cloud sampled ~1 mm apart still blocks the line between two of its points
POINT_TOLERANCE_MM = 0.75


@dataclass(frozen=True)
class Probe:
    aperture_mm: float = 38.4
    elevation_mm: float = 4.0
    depth_mm: float = 30.0
    elements: int = 32
    max_shadow: float = 0.5
    margin_mm: float = 0.0  # bone counts this much beyond the slab (a cloud's unseen edges)
    bracket_mm: float = 25.0  # bone this near on both sides makes a clear beam a window


@dataclass(frozen=True)
class Window:
    clearance_mm: float  # beam slab to the nearest bone under the aperture's central half
    shadow: float  # share of the aperture's lines that meet bone
    centre_clear: bool  # the probe's centre line meets no bone
    in_window: bool
    bracketed: bool = False  # bone under the aperture on both sides of the slab, within reach

    @property
    def status(self) -> str:
        """'in', 'outside' or 'unknown' (clear, but no bone on one side to make it a window)."""
        if not self.in_window:
            return "outside"
        return "in" if self.bracketed else "unknown"


def probe_frame(beam: np.ndarray, aperture: np.ndarray) -> np.ndarray:
    """Rows: along the aperture, across it (elevation), along the beam; orthonormal."""
    w = np.asarray(beam, float) / np.linalg.norm(beam)
    u = np.asarray(aperture, float) - (np.asarray(aperture, float) @ w) * w
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(w, u), w])


def check(
    tree: cKDTree, position: np.ndarray, beam: np.ndarray, aperture: np.ndarray, probe: Probe
) -> Window:
    """The window at one waypoint against the bone points held by ``tree``."""
    half = probe.aperture_mm / 2
    side = max(probe.elevation_mm + 20, probe.elevation_mm / 2 + probe.bracket_mm)
    reach = float(np.sqrt(half**2 + probe.depth_mm**2 + side**2))
    near = tree.data[tree.query_ball_point(position, reach)]
    local = (near - position) @ probe_frame(beam, aperture).T
    u, v, w = local.T
    under = (np.abs(w) <= probe.depth_mm) & (np.abs(u) <= half + POINT_TOLERANCE_MM)
    if not under.any():
        return Window(float("inf"), 0.0, True, True)
    u, v = u[under], v[under]
    slab = probe.elevation_mm / 2 + probe.margin_mm
    central = np.abs(u) <= half / 2
    clearance = float(np.abs(v[central]).min() - slab) if central.any() else float("inf")
    pitch = probe.aperture_mm / probe.elements
    centres = (np.arange(probe.elements) + 0.5) * pitch - half
    width = max(pitch / 2, POINT_TOLERANCE_MM)
    in_slab = np.abs(v) <= slab
    hit = np.abs(u[in_slab][None, :] - centres[:, None]) <= width
    shadow = float(hit.any(axis=1).mean()) if in_slab.any() else 0.0
    centre_clear = not bool((in_slab & (np.abs(u) <= max(slab, POINT_TOLERANCE_MM))).any())
    near_side = np.abs(v) <= slab + probe.bracket_mm
    bracketed = bool((near_side & (v < -slab)).any() and (near_side & (v > slab)).any())
    in_window = centre_clear and shadow <= probe.max_shadow
    return Window(clearance, shadow, centre_clear, in_window, bracketed)
