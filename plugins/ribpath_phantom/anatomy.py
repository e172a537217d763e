"""A parametric thorax: subject parameters sampled from a seed, and the anatomy they make.

Body frame: LPS millimetres (x to the patient's left, y posterior, z superior), the origin on the
body axis at the level of the first rib's head. The rib cage is one smooth surface (an elliptic
cylinder whose width and depth vary with height); ribs and costal cartilages are tubes lying on
it, the sternum a tube on its anterior midline, the spine a tube on its posterior midline. Soft
tissue is layered by distance from that surface; organs fill it. A smooth random displacement
field deforms everything on top.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

from .tubes import Tube, resample_by_length

SIDES = {"L": 1.0, "R": -1.0}
RIBS = tuple(range(1, 11))
ROI_RIBS = (2, 3, 4, 5)

AIR, SKIN, FAT, MUSCLE, SOFT, LUNG, HEART, LIVER, SPINE, STERNUM = range(10)
TISSUES = {
    AIR: "background",
    SKIN: "skin",
    FAT: "fat",
    MUSCLE: "muscle",
    SOFT: "soft_tissue",
    LUNG: "lung",
    HEART: "heart",
    LIVER: "liver",
    SPINE: "spine",
    STERNUM: "sternum",
}


def rib_label(side: str, k: int) -> int:
    return (10 if side == "L" else 20) + k


def cartilage_label(side: str, k: int) -> int:
    return (30 if side == "L" else 40) + k


def label_names() -> dict[int, str]:
    """Every value of the phantom's labelmap and its name."""
    names = dict(TISSUES)
    for side in SIDES:
        for k in RIBS:
            names[rib_label(side, k)] = f"rib_{side}{k}"
            names[cartilage_label(side, k)] = f"cartilage_{side}{k}"
    return names


# Cartilage lengths (mm, mean anatomy) after Holcombe et al. and the issue's literature values.
CARTILAGE_MM = {1: 22, 2: 30, 3: 43, 4: 56, 5: 70, 6: 98, 7: 118, 8: 70, 9: 55, 10: 40}
# Where cartilages 1-7 meet the sternum: fraction of the sternal body below the sternal angle.
STERNAL_FRACTION = {3: 0.26, 4: 0.50, 5: 0.70, 6: 0.87, 7: 1.0}
# Cage half-width and half-depth profiles (fraction of the widest) by height below rib 1 (mm).
CAGE_Z = np.array([60.0, 0, -50, -100, -150, -200, -250, -300, -350, -420])
CAGE_A = np.array([0.50, 0.52, 0.72, 0.86, 0.95, 1.0, 1.0, 0.97, 0.95, 0.95])
CAGE_B = np.array([0.62, 0.64, 0.78, 0.90, 0.97, 1.0, 1.0, 0.98, 0.95, 0.95])


@dataclass(frozen=True)
class Subject:
    """The sampled parameters of one synthetic person (lengths in mm, HU in Hounsfield units)."""

    scale: float
    body_mass: float  # 0 slim .. 1 heavy; drives fat and torso size
    torso_width_mm: float
    torso_depth_mm: float
    fat_mm: float
    pectoral_mm: float
    rib_slope: float
    intercostal: float
    cartilage_factor: tuple[float, ...]
    sternum_length: float
    sternum_width: float
    asymmetry: float
    rib_height_mm: float
    rib_thickness_mm: float
    rib_cortex_mm: float
    cartilage_height_mm: float
    cartilage_thickness_mm: float
    diaphragm_mm: float
    age: float
    hu: dict[str, float] = field(default_factory=dict)
    noise_hu: float = 15.0

    def table(self) -> dict[str, float]:
        """Flat numbers for a scene table and the cohort statistics."""
        out: dict[str, float] = {}
        for k, v in asdict(self).items():
            if isinstance(v, tuple):
                out.update({f"{k}_{i + 1}": float(x) for i, x in enumerate(v)})
            elif isinstance(v, dict):
                out.update({f"hu_{n}": float(x) for n, x in v.items()})
            else:
                out[k] = float(v)
        return out


def _clipped(rng: np.random.Generator, mean: float, sd: float, lo: float, hi: float) -> float:
    return float(np.clip(rng.normal(mean, sd), lo, hi))


def sample_subject(rng: np.random.Generator, variation: float = 1.0) -> Subject:
    """Draw one subject; ``variation`` 0 gives the mean anatomy, 1 the cohort's spread."""
    v = float(variation)

    def n(mean: float, sd: float, rel_lo: float, rel_hi: float) -> float:
        return _clipped(rng, mean, sd * v, mean + (rel_lo - mean) * v, mean + (rel_hi - mean) * v)

    scale = n(1.0, 0.045, 0.9, 1.1)
    mass = float(np.clip(0.3 + v * (rng.beta(1.6, 3.0) - 0.35), 0, 1))
    width = float(np.clip(scale * (300 + 80 * mass) + v * rng.normal(0, 10), 280, 380))
    depth = float(np.clip(scale * (190 + 60 * mass) + v * rng.normal(0, 8), 180, 260))
    common = n(1.0, 0.06, 0.87, 1.13)
    cart = tuple(float(np.clip(common * n(1.0, 0.04, 0.92, 1.08), 0.85, 1.15)) for _ in RIBS)
    hu = {
        "lung": n(-800, 30, -850, -700),
        "fat": n(-105, 6, -120, -90),
        "muscle": n(52, 3, 45, 58),
        "soft_tissue": n(45, 3, 40, 50),
        "skin": n(40, 5, 30, 50),
        "heart": n(45, 3, 40, 50),
        "liver": n(58, 3, 50, 65),
        "cartilage": n(120, 10, 95, 145),
        "trabecular": n(230, 20, 200, 300),
        "cortical": n(850, 90, 700, 1100),
        "calcified": n(350, 60, 200, 500),
    }
    return Subject(
        scale=scale,
        body_mass=mass,
        torso_width_mm=width,
        torso_depth_mm=depth,
        fat_mm=5 + 25 * mass * (1 + v * (0.4 * rng.random() - 0.2)),
        pectoral_mm=n(6, 1.5, 3, 10),
        rib_slope=n(1.0, 0.08, 0.85, 1.15),
        intercostal=n(1.0, 0.06, 0.87, 1.15),
        cartilage_factor=cart,
        sternum_length=n(1.0, 0.05, 0.9, 1.1),
        sternum_width=n(1.0, 0.05, 0.9, 1.1),
        asymmetry=n(0.0, 0.02, -0.05, 0.05),
        rib_height_mm=n(12.0, 0.8, 10.5, 13.5),
        rib_thickness_mm=n(6.0, 0.4, 5.2, 6.8),
        rib_cortex_mm=n(1.2, 0.12, 1.0, 1.5),
        cartilage_height_mm=n(12.5, 0.7, 11.0, 14.0),
        cartilage_thickness_mm=n(9.5, 0.6, 8.5, 10.5),
        diaphragm_mm=n(0.0, 8.0, -20, 20),
        age=float(np.clip(50 + v * rng.normal(0, 15), 20, 85)),
        hu=hu,
        noise_hu=float(np.clip(17 + v * rng.normal(0, 4), 10, 25)),
    )


@dataclass(frozen=True)
class SmoothField:
    """A smooth random displacement field: a sum of plane waves (mm)."""

    wave: np.ndarray  # (M, 3) wave vectors, rad/mm
    phase: np.ndarray  # (M,)
    amplitude: np.ndarray  # (M, 3) mm

    @classmethod
    def sample(cls, rng: np.random.Generator, rms_mm: float, wavelength_mm: float = 100.0):
        m = 6
        direction = rng.normal(size=(m, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        lam = wavelength_mm * rng.uniform(0.8, 1.25, size=m)
        wave = direction * (2 * np.pi / lam)[:, None]
        amp = rng.normal(size=(m, 3)) * rms_mm * np.sqrt(2.0 / (3 * m))
        return cls(wave, rng.uniform(0, 2 * np.pi, m), amp)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Displacement u(X) at undeformed points X (N x 3)."""
        return np.sin(np.asarray(points) @ self.wave.T + self.phase) @ self.amplitude

    def forward(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points) + self(points)

    def inverse(self, points: np.ndarray, iterations: int = 12) -> np.ndarray:
        """X with X + u(X) = x, by fixed-point iteration (u is small and smooth)."""
        x = np.asarray(points, float)
        out = x.copy()
        for _ in range(iterations):
            out = x - self(out)
        return out


class Anatomy:
    """The geometry of one subject in the (undeformed) body frame, plus its deformation."""

    def __init__(self, subject: Subject, deformation: SmoothField) -> None:
        self.subject = s = subject
        self.deformation = deformation
        self.vertebra_mm = 24.0 * s.scale * s.intercostal
        self.skin_mm = 2.0
        self.wall_mm = s.cartilage_thickness_mm / 2  # outer face of the chest wall
        self.pleura_mm = s.cartilage_thickness_mm / 2 + 2.5  # parietal pleura under the wall
        self.posterior_muscle_mm = 22.0 * s.scale
        self.lateral_muscle_mm = 18.0 * s.scale
        outer = self.wall_mm + s.fat_mm + self.skin_mm
        self.a_max = s.torso_width_mm / 2 - outer - self.lateral_muscle_mm
        self.b_max = (s.torso_depth_mm - 2 * outer - s.pectoral_mm - self.posterior_muscle_mm) / 2
        zk = CAGE_Z * s.scale * s.intercostal
        self._a = PchipInterpolator(zk[::-1], (CAGE_A * self.a_max)[::-1], extrapolate=False)
        self._b = PchipInterpolator(zk[::-1], (CAGE_B * self.b_max)[::-1], extrapolate=False)
        self._zk = zk
        self.tubes: dict[str, Tube] = {}
        self._build_sternum()
        self._build_costal_arcs()
        self._build_spine()
        self._build_organs()

    # ---------------------------------------------------------------- cage surface
    def half_width(self, z: np.ndarray, side: np.ndarray | float) -> np.ndarray:
        zc = np.clip(z, self._zk[-1], self._zk[0])
        return self._a(zc) * (1 + np.asarray(side) * self.subject.asymmetry / 2)

    def half_depth(self, z: np.ndarray) -> np.ndarray:
        return self._b(np.clip(z, self._zk[-1], self._zk[0]))

    def cage_point(self, psi: np.ndarray, z: np.ndarray, side: float) -> np.ndarray:
        """Point of the cage surface at angle ``psi`` (0 posterior, pi anterior) and height z."""
        a, b = self.half_width(z, side), self.half_depth(z)
        return np.stack([side * a * np.sin(psi), b * np.cos(psi), np.asarray(z, float)], -1)

    def cage_outward(self, psi: np.ndarray, z: np.ndarray, side: float) -> np.ndarray:
        a, b = self.half_width(z, side), self.half_depth(z)
        g = np.stack([side * np.sin(psi) / a, np.cos(psi) / b, np.zeros_like(psi)], -1)
        return g / np.linalg.norm(g, axis=-1, keepdims=True)

    def cage_angle(self, p: np.ndarray, side: float) -> float:
        a, b = self.half_width(p[2], side), self.half_depth(p[2])
        return float(np.arctan2(abs(p[0]) / a, p[1] / b))

    # ---------------------------------------------------------------- skeleton
    def _build_sternum(self) -> None:
        s = self.subject
        f = s.scale * s.sternum_length
        self.manubrium_mm, self.body_mm, self.xiphoid_mm = 48 * f, 90 * f, 22 * f
        total = self.manubrium_mm + self.body_mm + self.xiphoid_mm
        self.sternum_top = -1.45 * self.vertebra_mm
        m, bo = self.manubrium_mm, self.body_mm
        knots = np.array(
            [
                0,
                0.3 * m,
                0.75 * m,
                m,
                m + 0.3 * bo,
                m + 0.7 * bo,
                m + bo,
                m + bo + 0.4 * self.xiphoid_mm,
                total,
            ]
        )
        widths = np.array([46, 52, 44, 28, 31, 34, 30, 18, 8]) * s.sternum_width * s.scale
        thick = np.array([13, 14, 13, 11, 11, 11, 10, 6, 4]) * s.scale
        self._sternum_width = PchipInterpolator(knots, widths)
        z = self.sternum_top - np.linspace(0, total, int(total / 0.5) + 1)
        centre = np.stack([np.zeros_like(z), -self.half_depth(z), z], -1)
        depth_from_top = self.sternum_top - z
        outward = np.tile([0.0, -1.0, 0.0], (len(z), 1))
        self.tubes["sternum"] = Tube.sweep(
            "sternum",
            STERNUM,
            centre,
            outward,
            self._sternum_width(depth_from_top) / 2,
            PchipInterpolator(knots, thick)(depth_from_top) / 2,
            exponent=3.0,
            cortical_mm=1.0,
        )
        angle = self.sternum_top - m
        self.sternal_z = {1: self.sternum_top - 0.35 * m, 2: angle}
        self.sternal_z.update({k: angle - fr * bo for k, fr in STERNAL_FRACTION.items()})

    def sternum_half_width(self, z: float) -> float:
        return float(self._sternum_width(self.sternum_top - z)) / 2

    def _build_costal_arcs(self) -> None:
        s = self.subject
        for side, sign in SIDES.items():
            for k in RIBS:
                z_post = -(k - 1) * self.vertebra_mm
                drop = s.rib_slope * (30 + 9 * (k - 1)) * s.scale
                length = CARTILAGE_MM[k] * s.scale * s.cartilage_factor[k - 1]
                if k <= 7:
                    z_end = self.sternal_z[k]
                    x_end = self.sternum_half_width(z_end) - 3.0
                    psi_end = np.pi - np.arcsin(x_end / self.half_width(z_end, sign))
                else:  # false ribs join the cartilage above
                    above = self.tubes[f"cartilage_{side}{k - 1}"]
                    end = above.at(np.array([0.55]))[0][0]
                    z_end, psi_end = end[2], self.cage_angle(end, sign)
                self._arc(side, sign, k, z_post, drop, z_end, psi_end, length)

    def _arc(self, side, sign, k, z_post, drop, z_end, psi_end, length) -> None:
        s = self.subject
        u = np.linspace(0, 1, 700)
        psi0 = 0.12
        psi = psi0 + u * (psi_end - psi0)
        planar = self.cage_point(psi, np.full_like(u, z_end), sign)
        seg = np.linalg.norm(np.diff(planar, axis=0), axis=1)
        remaining = np.concatenate([[0], np.cumsum(seg[::-1])])[::-1]
        u_cc = float(np.clip(np.interp(-length, -remaining, u), 0.45, 0.97))
        z_low = min(z_post - drop, z_end - 1.0)
        zs = PchipInterpolator(
            [0, 0.3, u_cc, 1], [z_post, z_post - 0.2 * (z_post - z_low), z_low, z_end]
        )(u)
        pts = self.cage_point(psi, zs, sign)
        # the rib's neck runs from the vertebral body to where the rib meets the cage surface
        spine = np.array([0.0, float(self.spine_y(zs[0])), zs[0]])
        neck = spine + np.linspace(0.5, 1.0, 12)[:-1, None] * (pts[0] - spine)
        pts = np.concatenate([neck, pts])
        arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        split = int(np.searchsorted(arc, arc[-1] - length))
        rib = resample_by_length(pts[: split + 1], 0.5)
        cart = resample_by_length(pts[split:][::-1], 0.5)  # from the sternal end outwards
        for name, label, centre, hh, ht, cortex in (
            (
                f"rib_{side}{k}",
                rib_label(side, k),
                rib,
                s.rib_height_mm / 2,
                s.rib_thickness_mm / 2,
                s.rib_cortex_mm,
            ),
            (
                f"cartilage_{side}{k}",
                cartilage_label(side, k),
                cart,
                s.cartilage_height_mm / 2 * (0.85 if k > 7 else 1.0),
                s.cartilage_thickness_mm / 2 * (0.85 if k > 7 else 1.0),
                0.0,
            ),
        ):
            angles = np.array([self.cage_angle(p, sign) for p in centre])
            outward = self.cage_outward(angles, centre[:, 2], sign)
            self.tubes[name] = Tube.sweep(name, label, centre, outward, hh, ht, cortical_mm=cortex)

    def _build_spine(self) -> None:
        z = np.arange(self._zk[0] + 40, self._zk[-1] - 40, -0.5)
        centre = np.stack([np.zeros_like(z), self.spine_y(z), z], -1)
        outward = np.tile([0.0, 1.0, 0.0], (len(z), 1))
        r = 18.0 * self.subject.scale
        self.tubes["spine"] = Tube.sweep("spine", SPINE, centre, outward, r, r, cortical_mm=1.5)

    def spine_y(self, z: np.ndarray) -> np.ndarray:
        return self.half_depth(z) - 22.0 * self.subject.scale

    def _build_organs(self) -> None:
        s = self.subject
        self.dome_right = self.sternal_z[5] - 5 + s.diaphragm_mm
        self.dome_left = self.dome_right - 15
        self.apex_z = 15.0
        self.heart_centre = np.array([0.2 * self.a_max, -0.3 * self.b_max, self.sternal_z[5]])
        self.heart_axes = np.array([0.42 * self.a_max, 0.5 * self.b_max, 55 * s.scale])

    def paint_order(self) -> list[Tube]:
        """Tubes in the order they overwrite each other (the sternum last: cartilages end in it)."""
        t = self.tubes
        return (
            [t["spine"]]
            + [t[n] for n in t if n.startswith("rib_")]
            + [t[n] for n in t if n.startswith("cartilage_")]
            + [t["sternum"]]
        )

    # ---------------------------------------------------------------- soft tissue
    def diaphragm(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        off = 0.35 * self.a_max
        # domes fall off laterally and posteriorly (the costophrenic recesses reach lowest)
        back = 0.003 * y**2 + 0.6 * np.maximum(y + 0.3 * self.b_max, 0)
        right = self.dome_right - 0.005 * (x + off) ** 2 - back
        left = self.dome_left - 0.005 * (x - off) ** 2 - back
        return np.maximum(right, left)

    def soft_labels(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Tissue labels (no bone or cartilage) at undeformed body-frame points."""
        s = self.subject
        side = np.where(x >= 0, 1.0, -1.0)
        a, b = self.half_width(z, side), self.half_depth(z)
        X, Y = x / a, y / b
        r = np.sqrt(X**2 + Y**2)
        delta = (r - 1.0) * np.hypot(x, y) / np.maximum(r, 1e-9)
        cos_psi = Y / np.maximum(r, 1e-9)
        muscle = s.pectoral_mm + (self.posterior_muscle_mm - s.pectoral_mm) * (1 + cos_psi) / 2
        muscle = muscle + (
            self.lateral_muscle_mm - (s.pectoral_mm + self.posterior_muscle_mm) / 2
        ) * (1 - cos_psi**2)
        muscle = muscle * (1 - 0.7 * np.exp(-((x / 20.0) ** 2)) * (cos_psi < 0))
        out = np.full(x.shape, AIR, np.uint8)
        edge = self.wall_mm + muscle
        fat = s.fat_mm * (0.7 + 0.3 * cos_psi)  # thinnest over the anterior chest wall
        out[delta < edge + fat + self.skin_mm] = SKIN
        out[delta < edge + fat] = FAT
        out[delta < edge] = MUSCLE
        inside = delta < -self.pleura_mm
        dome = self.diaphragm(x, y)
        above = z > dome
        heart = (
            np.sum(((np.stack([x, y, z], -1) - self.heart_centre) / self.heart_axes) ** 2, -1) < 1
        )
        # narrow behind the sternum (the lungs' anterior margins nearly meet), wider behind
        mediastinum = (np.abs(x) < 10 * s.scale + 0.35 * (y + b)) | (above & heart)
        lung = inside & above & (z < self.apex_z) & ~mediastinum
        out[inside] = SOFT
        out[lung] = LUNG
        out[inside & above & heart] = HEART
        liver = inside & ~above & (x < 0.25 * self.a_max) & (z > dome - 160 * s.scale)
        out[liver] = LIVER
        return out

    def labels_at(self, points: np.ndarray) -> np.ndarray:
        """Full labels (tissue, bone, cartilage) at undeformed body-frame points (N x 3)."""
        pts = np.asarray(points, float)
        out = self.soft_labels(pts[:, 0], pts[:, 1], pts[:, 2])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        for tube in self.paint_order():
            box_lo, box_hi = tube.chunk_boxes
            hit = np.all((box_hi >= lo) & (box_lo <= hi), axis=1)
            if not hit.any():
                continue
            a = np.maximum(box_lo[hit].min(axis=0), lo)
            b = np.minimum(box_hi[hit].max(axis=0), hi)
            idx = np.flatnonzero(np.all((pts >= a) & (pts <= b), axis=1))
            if len(idx):
                e, _, _ = tube.locate(pts[idx])
                out[idx[e <= 0]] = tube.label
        return out

    def skin_y(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Anterior skin surface: the y where the body begins at undeformed (x, z), to 0.02 mm
        (a 1 mm search, then a fine one inside the step that crossed the skin)."""
        x, z = np.asarray(x, float)[:, None], np.asarray(z, float)[:, None]
        lo, _ = self.extent()
        coarse = np.arange(lo[1], 0.0, 1.0)
        inside = self.soft_labels(x + 0 * coarse, coarse + 0 * x, z + 0 * coarse) != AIR
        start = coarse[np.maximum(np.argmax(inside, axis=1) - 1, 0)][:, None]
        fine = start + np.arange(0.0, 1.0 + 1e-9, 0.02)
        inside = self.soft_labels(x + 0 * fine, fine, z + 0 * fine) != AIR
        return fine[np.arange(len(fine)), np.argmax(inside, axis=1)] - 0.01

    def tissue_hu(self) -> np.ndarray:
        """HU of each tissue label (index = label), bone and cartilage excluded."""
        hu = self.subject.hu
        table = np.zeros(len(TISSUES), np.float32)
        table[AIR] = -1000
        for label, name in TISSUES.items():
            if name in hu:
                table[label] = hu[name]
        table[SPINE] = table[STERNUM] = hu["trabecular"]
        return table

    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners (mm) of the box holding the body part a chest CT covers."""
        s = self.subject
        lowest = min(t.centre[:, 2].min() for n, t in self.tubes.items() if n.startswith("rib_"))
        a = self.a_max * (1 + abs(s.asymmetry) / 2)
        out = self.wall_mm + s.fat_mm + self.skin_mm
        x = a + out + self.lateral_muscle_mm + 10
        lo = np.array([-x, -self.b_max - out - s.pectoral_mm - 10, lowest - 25])
        hi = np.array([x, self.b_max + out + self.posterior_muscle_mm + 10, 30.0])
        return lo, hi

    def foci(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Calcified foci (x, y, z, radius) in cartilages, more with age."""
        out = {}
        lam = max(0.0, (self.subject.age - 35) / 15)
        for name, tube in self.tubes.items():
            if not name.startswith("cartilage_"):
                continue
            n = rng.poisson(lam)
            c, nrm, bn, a, b = tube.at(rng.uniform(0.1, 0.9, n))
            off = rng.uniform(-0.5, 0.5, (n, 2))
            pts = c + off[:, :1] * a[:, None] * bn + off[:, 1:] * b[:, None] * nrm
            out[name] = np.column_stack([pts, rng.uniform(0.8, 2.0, n)])
        return out


def body_to_robot(rng: np.random.Generator, tilt_deg: float, yaw_deg: float) -> np.ndarray:
    """A patient's rigid pose under the robot: supine (anterior up, head along +x), tilted and
    turned at random, anywhere in front of the robot base."""
    supine = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # columns: body x, y, z in robot
    rx, ry = np.radians(rng.uniform(-tilt_deg, tilt_deg, 2))
    rz = np.radians(rng.uniform(-yaw_deg, yaw_deg))

    def rot(axis: int, t: float) -> np.ndarray:
        c, s_ = np.cos(t), np.sin(t)
        i, j = [(1, 2), (0, 2), (0, 1)][axis]
        m = np.eye(3)
        m[i, i] = m[j, j] = c
        m[i, j], m[j, i] = (-s_, s_) if axis != 1 else (s_, -s_)
        return m

    pose = np.eye(4)
    pose[:3, :3] = rot(2, rz) @ rot(1, ry) @ rot(0, rx) @ supine
    pose[:3, 3] = np.array([550.0, 0.0, 150.0]) + rng.uniform(-150, 150, 3)
    return pose
