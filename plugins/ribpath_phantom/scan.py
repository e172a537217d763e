"""The robot's scan: probe geometry, line scans over the anterior chest, poses and tracking.

The probe is held normal to the skin and moved along lines at constant speed: lateral lines
along the intercostal spaces of ribs 2-5 (image plane sagittal, so cartilages appear in
cross-section) and cranio-caudal lines beside the sternum (image plane transverse). Robot poses
are sampled at 100 Hz, images at 30 fps; a frame's recorded pose is the robot pose interpolated
at the image timestamp (plus an optional temporal offset and tracking noise) times the
image-to-probe calibration, as a tracked ultrasound system records it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from ribpath.geometry import interpolate_poses

from .anatomy import Anatomy

ROBOT_HZ, IMAGE_FPS = 100.0, 30.0
# the outer lateral lines (2-3, 4-5) are the only ones to image cartilages 2 and 5: each runs
# at most this far from that arc, so the whole cartilage is in view and, where the space widens
# laterally, the rib on its other side is out of it (a frame showing a rib with a cartilage is a
# transition frame, which P_us leaves out unless told to take the cartilage ends they show)
OUTER_ARC_MM = 8.0


@dataclass(frozen=True)
class Probe:
    """A linear probe like a 12L3, imaged at the size the segmentation network takes."""

    width_px: int = 320
    height_px: int = 240
    aperture_mm: float = 38.4
    depth_mm: float = 35.0
    frequency_mhz: float = 7.5
    focus_mm: float = 20.0
    scanlines: int = 160  # traced lines; pixel columns between them are interpolated

    @property
    def spacing(self) -> tuple[float, float]:
        return self.aperture_mm / self.width_px, self.depth_mm / self.height_px

    def image_to_probe(self) -> np.ndarray:
        """Image mm (from the first pixel's centre; x columns, y rows) to the probe frame
        (origin at the centre of the transducer face, x along the aperture, z the beam)."""
        sx, sy = self.spacing
        m = np.eye(4)
        m[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
        m[:3, 3] = [-self.aperture_mm / 2 + sx / 2, 0.0, sy / 2]
        return m


@dataclass(frozen=True)
class Line:
    """One line scan: a polyline of (x, z) points in undeformed body coordinates; ``plane``
    names the image plane, ``space`` the intercostal space a lateral line follows ("2-3")."""

    path: tuple[tuple[float, float], ...]
    plane: str  # "sagittal" (aperture along z) or "transverse" (aperture along x)
    space: str = ""

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(np.asarray(self.path), axis=0), axis=1).sum())

    def at(self, fractions: np.ndarray) -> np.ndarray:
        """(x, z) points at fractions of the line's length."""
        xz = np.asarray(self.path)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xz, axis=0), axis=1))])
        s = np.asarray(fractions) * arc[-1]
        return np.column_stack([np.interp(s, arc, xz[:, 0]), np.interp(s, arc, xz[:, 1])])


def _costal_arc(anatomy: Anatomy, side: str, k: int) -> np.ndarray:
    """Front of costal arc k, from the sternum out to its widest point: cartilage, then rib."""
    arc = np.concatenate(
        [anatomy.tubes[f"cartilage_{side}{k}"].centre, anatomy.tubes[f"rib_{side}{k}"].centre[::-1]]
    )
    return arc[: int(np.argmax(np.abs(arc[:, 0]))) + 1]


def _space_z(anatomy: Anatomy, k: int, x: np.ndarray, hold: str = "") -> np.ndarray:
    """Cranio-caudal level of intercostal space k / k + 1 at each lateral x: midway between
    the two costal arcs, but at most ``OUTER_ARC_MM`` from the ``hold`` ("upper" or "lower")
    one."""
    z = np.empty_like(x)
    for side in "LR":
        arcs = [_costal_arc(anatomy, side, j) for j in (k, k + 1)]
        here = (x >= 0) == (arcs[0][-1, 0] >= 0)  # the midline goes with one side
        upper, lower = (np.interp(np.abs(x[here]), np.abs(c[:, 0]), c[:, 2]) for c in arcs)
        mid = (upper + lower) / 2
        if hold == "upper":
            mid = np.maximum(mid, upper - OUTER_ARC_MM)
        elif hold == "lower":
            mid = np.minimum(mid, lower + OUTER_ARC_MM)
        z[here] = mid
    return z


def scan_lines(anatomy: Anatomy) -> list[Line]:
    """Lateral lines along the intercostal spaces 2-3, 3-4 and 4-5 and cranio-caudal lines
    beside the sternum, reaching ribs 1 and 6.

    The lateral lines follow the spaces as they slope down from the sternum, as a sonographer
    scans between ribs: a straight line at the 4-5 level ends above the lateral ends of
    cartilage 5, which the path's lowest waypoints depend on.
    """
    z = anatomy.sternal_z
    reach = max(
        abs(anatomy.tubes[f"cartilage_{s}{k}"].centre[-1, 0]) for s in "LR" for k in (2, 3, 4, 5)
    )
    x = np.linspace(-(reach + 25.0), reach + 25.0, 121)
    lines = [
        Line(
            tuple(zip(x.tolist(), _space_z(anatomy, k, x, hold).tolist(), strict=True)),
            "sagittal",
            f"{k}-{k + 1}",
        )
        for k, hold in ((2, "upper"), (3, ""), (4, "lower"))
    ]
    side = anatomy.sternum_half_width(z[3]) + 28.0
    for sx in (side, -side):
        lines.append(Line(((sx, z[1] + 10.0), (sx, z[6] - 10.0)), "transverse"))
    return lines


def _skin_frames(anatomy: Anatomy, xz: np.ndarray, plane: str) -> tuple[np.ndarray, np.ndarray]:
    """Skin points (deformed body frame) and probe rotations (columns: aperture, elevation,
    beam) at undeformed (x, z) samples along a line."""
    h = 4.0
    offsets = np.array([[0, 0], [h, 0], [-h, 0], [0, h], [0, -h]])
    q = (xz[:, None, :] + offsets[None]).reshape(-1, 2)
    y = anatomy.skin_y(q[:, 0], q[:, 1])
    pts = anatomy.deformation.forward(np.column_stack([q[:, 0], y, q[:, 1]])).reshape(-1, 5, 3)
    tx, tz = pts[:, 1] - pts[:, 2], pts[:, 3] - pts[:, 4]
    tx = gaussian_filter1d(tx, 3, axis=0, mode="nearest")
    tz = gaussian_filter1d(tz, 3, axis=0, mode="nearest")
    outward = np.cross(tz, tx)
    outward *= np.where(outward[:, 1:2] > 0, -1.0, 1.0)  # anterior is -y
    beam = -outward / np.linalg.norm(outward, axis=1, keepdims=True)
    along = tz if plane == "sagittal" else tx
    aperture = along - np.sum(along * beam, axis=1, keepdims=True) * beam
    aperture /= np.linalg.norm(aperture, axis=1, keepdims=True)
    elevation = np.cross(beam, aperture)
    return pts[:, 0], np.stack([aperture, elevation, beam], axis=-1)


@dataclass(frozen=True)
class Acquisition:
    """Poses of one sweep: true image poses (body frame, for imaging) and the recording."""

    image_to_body: np.ndarray  # (N, 4, 4) true pose of each image, deformed body frame
    image_to_reference: np.ndarray  # (N, 4, 4) recorded (tracked) pose, robot frame
    timestamps: np.ndarray  # (N,) s
    speed_mm_s: float
    spaces: tuple[str, ...] = ()  # per frame: the intercostal space its line follows, or ""


def acquire(
    anatomy: Anatomy,
    pose: np.ndarray,
    probe: Probe,
    frames: int,
    rng: np.random.Generator,
    pressure_mm: float = 0.0,
    temporal_offset_s: float = 0.0,
    noise_mm: float = 0.0,
    noise_deg: float = 0.0,
) -> Acquisition:
    """Plan the lines, move the probe along them, and record what the tracker reports."""
    lines = scan_lines(anatomy)
    total = sum(line.length for line in lines)
    speed = total / (frames / IMAGE_FPS)
    counts = np.diff(np.round(np.cumsum([0] + [ln.length for ln in lines]) / total * frames))
    i2p = probe.image_to_probe()
    true_poses, rec, stamps, spaces = [], [], [], []
    t0 = 0.0
    for line, n in zip(lines, counts.astype(int), strict=True):
        duration = line.length / speed
        rt = np.arange(0.0, duration + 1.5 / ROBOT_HZ, 1.0 / ROBOT_HZ)
        # the skin is found every 0.5 mm along the line; robot poses interpolate between
        knots = np.linspace(0, 1, max(2, int(line.length / 0.5) + 1))
        xz = line.at(knots)
        skin, rot = _skin_frames(anatomy, xz, line.plane)
        at_knots = np.tile(np.eye(4), (len(knots), 1, 1))
        at_knots[:, :3, :3] = rot
        at_knots[:, :3, 3] = skin + pressure_mm * rot[:, :, 2]
        probe_body = interpolate_poses(knots * duration, at_knots, np.clip(rt, 0, duration))
        robot = pose @ probe_body
        # rounding the frame counts can put the last frame a fraction of a frame past the end:
        # the probe has stopped there
        it = (np.arange(n) + 0.5) / IMAGE_FPS
        true_poses.append(interpolate_poses(rt, probe_body, np.minimum(it, rt[-1])) @ i2p)
        rec.append(interpolate_poses(rt, robot, np.clip(it + temporal_offset_s, 0, rt[-1])) @ i2p)
        stamps.append(t0 + it)
        spaces += [line.space] * n
        t0 += rt[-1] + 2.0  # the robot takes 2 s to move to the next line
    recorded = np.concatenate(rec)
    if noise_mm or noise_deg:
        recorded = _jitter(recorded, rng, noise_mm, noise_deg)
    return Acquisition(
        np.concatenate(true_poses),
        recorded,
        np.concatenate(stamps),
        float(speed),
        tuple(spaces),
    )


def _jitter(poses: np.ndarray, rng: np.random.Generator, mm: float, deg: float) -> np.ndarray:
    out = poses.copy()
    turn = Rotation.from_rotvec(np.radians(deg) * rng.normal(size=(len(poses), 3)))
    out[:, :3, :3] = turn.as_matrix() @ poses[:, :3, :3]
    out[:, :3, 3] += rng.normal(0, mm, size=(len(poses), 3))
    return out
