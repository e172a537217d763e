"""B-mode image formation, per-frame masks and frame classes, from the anatomy in the plane.

Ray-based, after Buerger et al. (2013): along each scanline, in depth order, the echo is the
tissue's scattering plus the interface reflection (amplitude coefficient (Z2-Z1)/(Z2+Z1)),
weighted by what the sound has left after every interface above (1 - r^2 each, both ways) and
the round-trip attenuation exp(-alpha f d). Speckle is simulated in baseband: complex Gaussian
scatterers convolved with the pulse's envelope (Gaussian axially and laterally), which is the
RF model (Gaussian-modulated cosine) after demodulation. Lung gives a near-total reflection and
reverberation A-lines at multiples of its depth. Time-gain compensation and 60 dB-class log
compression make the 8-bit frame.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_opening, gaussian_filter

from .anatomy import FAT, HEART, LIVER, LUNG, MUSCLE, SKIN, SOFT, SPINE, STERNUM, Anatomy
from .scan import Probe

# name: (impedance MRayl, attenuation dB/cm/MHz, scattering amplitude relative to a full
# reflection; tissue speckle sits 25-40 dB below a strong specular echo)
TISSUE = {
    "gel": (1.46, 0.0, 0.0),
    "skin": (1.99, 1.2, 0.06),
    "fat": (1.38, 0.6, 0.012),
    "muscle": (1.68, 1.0, 0.022),
    "soft": (1.63, 0.7, 0.025),
    "lung": (0.0004, 40.0, 0.0),
    "heart": (1.60, 0.4, 0.01),
    "liver": (1.65, 0.5, 0.03),
    "bone": (7.0, 12.0, 0.02),
    "cartilage": (1.85, 0.8, 0.004),
}
PERICHONDRIUM = 0.18  # extra reflection where the beam enters cartilage (its fibrous sheath)
CLASSES = ("background", "cartilage", "rib", "sternum", "transition")
MASK_VALUES = {"cartilage": 1, "rib": 2, "sternum": 3}
BAND_MM = 1.0  # bone mask: this thick a band along the top edge
PLEURA_GAP_MM = 5.0  # cartilage mask reaches the pleura when it lies this close below
MIN_CARTILAGE_MM2 = 8.0  # a frame shows cartilage when its mask is at least this large
MIN_BONE_MM = 3.0  # ... and bone when its surface spans at least this width


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    by_label = {
        SKIN: "skin",
        FAT: "fat",
        MUSCLE: "muscle",
        SOFT: "soft",
        LUNG: "lung",
        HEART: "heart",
        LIVER: "liver",
        SPINE: "bone",
        STERNUM: "bone",
    }
    names = ["gel"] * 51
    for value, name in by_label.items():
        names[value] = name
    for value in range(11, 31):
        names[value] = "bone"
    for value in range(31, 51):
        names[value] = "cartilage"
    z, a, s = (np.array([TISSUE[n][i] for n in names], np.float32) for i in range(3))
    return z, a, s


IMPEDANCE, ATTENUATION, SCATTER = _tables()


@dataclass(frozen=True)
class Settings:
    """What changes between sweeps: gain, dynamic range, noise."""

    gain_db: float = 0.0
    dynamic_range_db: float = 60.0
    noise: float = 0.02

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Settings:
        return cls(rng.uniform(-4, 4), rng.uniform(50, 70), rng.uniform(0.01, 0.04))


def frame_points(probe: Probe, image_to_body: np.ndarray, anatomy: Anatomy) -> np.ndarray:
    """Undeformed body-frame positions (H, L, 3) along the probe's L scanlines.

    Scanline j runs down the middle of pixel columns j*f .. j*f+f-1 (f = width / L). The
    inverse deformation is exact on a 5 x 5 grid over the frame and bilinear in between (the
    field's wavelength is ~100 mm, the frame 38 mm wide: the error is < 0.1 mm).
    """
    sx, sy = probe.spacing
    f = probe.width_px // probe.scanlines
    rows = np.arange(probe.height_px) * sy
    cols = (np.arange(probe.scanlines) * f + (f - 1) / 2) * sx
    gr, gc = np.linspace(rows[0], rows[-1], 5), np.linspace(cols[0], cols[-1], 5)
    grid = np.stack(np.meshgrid(gc, gr, indexing="xy"), -1).reshape(-1, 2)
    world = grid @ image_to_body[:3, :2].T + image_to_body[:3, 3]
    disp = (anatomy.deformation.inverse(world) - world).reshape(5, 5, 3)
    wr, wc = _hat(rows, gr), _hat(cols, gc)
    full = np.stack([wr @ disp[..., k] @ wc.T for k in range(3)], -1)
    pts = rows[:, None, None] * image_to_body[:3, 1] + cols[None, :, None] * image_to_body[:3, 0]
    return pts + image_to_body[:3, 3] + full


def _hat(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Linear-interpolation weights (len(x), len(knots))."""
    eye = np.eye(len(knots))
    return np.stack([np.interp(x, knots, eye[i]) for i in range(len(knots))], axis=1)


def _widen(a: np.ndarray, probe: Probe) -> np.ndarray:
    """Scanline frames (B, H, L) to pixel frames (B, H, W) by repeating each line."""
    return np.repeat(a, probe.width_px // probe.scanlines, axis=2)


def masks_and_classes(labels: np.ndarray, probe: Probe) -> tuple[np.ndarray, np.ndarray]:
    """Annotation of label frames (B, H, L): masks (B, H, W; 0 none, 1 cartilage, 2 rib,
    3 sternum) and one class index per frame (into ``CLASSES``)."""
    sx, sy = probe.spacing
    sx *= probe.width_px // probe.scanlines
    b, h, _ = labels.shape
    rows = np.arange(h)[None, :, None]
    cart = (labels >= 31) & (labels <= 50)
    bone = ((labels >= 11) & (labels <= 30)) | (labels == STERNUM)
    big = h + 1

    def first(m: np.ndarray) -> np.ndarray:
        return np.where(m.any(axis=1), np.argmax(m, axis=1), big)[:, None, :]

    fc = first(cart)
    fc = np.where(fc < first(bone), fc, big)  # cartilage in a bone's shadow is not seen
    lc = np.where(cart.any(axis=1), h - 1 - np.argmax(cart[:, ::-1], axis=1), -1)[:, None, :]
    lc = np.where(fc < big, lc, -1)
    fl = first((labels == LUNG) & (rows > lc))
    reach = np.where((fl < big) & ((fl - lc) * sy <= PLEURA_GAP_MM), fl, lc + 1)
    masks = np.zeros(labels.shape, np.uint8)
    region = (rows >= fc) & (rows < reach)
    masks[binary_opening(region, np.ones((1, 9, 7), bool)) | (cart & (rows >= fc))] = MASK_VALUES[
        "cartilage"
    ]
    fb = first(bone & (rows < fc))
    band = (rows >= fb) & (rows < fb + max(1, round(BAND_MM / sy)))
    top = np.take_along_axis(labels, np.minimum(fb, h - 1), axis=1)
    masks[band & (top == STERNUM)] = MASK_VALUES["sternum"]
    masks[band & (top >= 11) & (top <= 30)] = MASK_VALUES["rib"]
    cart_mm2 = (masks == 1).sum(axis=(1, 2)) * sx * sy
    rib_mm = (masks == 2).any(axis=1).sum(axis=1) * sx
    stern_mm = (masks == 3).any(axis=1).sum(axis=1) * sx
    has_c = cart_mm2 >= MIN_CARTILAGE_MM2
    has_r, has_s = rib_mm >= MIN_BONE_MM, stern_mm >= MIN_BONE_MM
    cls = np.zeros(b, np.int64)
    cls[has_r] = CLASSES.index("rib")
    cls[has_s & (stern_mm >= rib_mm)] = CLASSES.index("sternum")
    cls[has_c] = CLASSES.index("cartilage")
    cls[has_c & (has_r | has_s)] = CLASSES.index("transition")
    return _widen(masks, probe), cls


def bmode(
    labels: np.ndarray, probe: Probe, settings: Settings, rng: np.random.Generator
) -> np.ndarray:
    """8-bit B-mode frames (B, H, W) from label frames (B, H, L)."""
    sx, sy = probe.spacing
    f = probe.width_px // probe.scanlines
    b, h, n = labels.shape
    z, alpha, scat = IMPEDANCE[labels], ATTENUATION[labels], SCATTER[labels]
    r = np.zeros_like(z)
    r[:, 1:] = (z[:, 1:] - z[:, :-1]) / (z[:, 1:] + z[:, :-1])
    sig_r, sig_c = 0.17 / sy, 0.32 / (sx * f)  # pulse envelope (mm -> samples)
    keep = 1.0 - r * r
    through = np.cumprod(keep, axis=1) / np.maximum(keep, 1e-6)  # interfaces above only
    loss_db = (2 * probe.frequency_mhz * sy / 10.0) * (np.cumsum(alpha, axis=1) - alpha)
    amp = through * np.power(np.float32(10.0), -loss_db / 20.0)
    unit = np.float32(2 * np.sqrt(np.pi * sig_r * sig_c) / np.sqrt(2))  # unit-RMS speckle
    re = rng.standard_normal((b, h, n), dtype=np.float32)
    im = rng.standard_normal((b, h, n), dtype=np.float32)
    lung = labels == LUNG
    cart = (labels >= 31) & (labels <= 50)
    entering = np.zeros_like(cart)
    entering[:, 1:] = cart[:, 1:] & ~cart[:, :-1]
    spec = amp * (np.abs(r) + PERICHONDRIUM * entering) * np.float32(np.sqrt(2 * np.pi) * sig_r)
    s_amp = amp * scat * unit * _striations(labels == MUSCLE, sig_r, rng)
    echo_re, echo_im = spec + s_amp * re, s_amp * im
    _reverberations(echo_re, echo_im, lung, re, im)
    field_re = gaussian_filter(echo_re, (0, sig_r, sig_c))
    field_im = gaussian_filter(echo_im, (0, sig_r, sig_c))
    noise = np.float32(settings.noise * 0.004)
    env = np.hypot(field_re + noise * im[:, ::-1], field_im + noise * re[:, ::-1])
    depth_cm = (np.arange(h, dtype=np.float32) * sy + sy / 2) / 10.0
    tgc_db = 2 * probe.frequency_mhz * 0.8 * depth_cm + settings.gain_db - 12.0
    env_db = 20 * np.log10(env + 1e-6) + tgc_db[None, :, None]
    scale = 255.0 / settings.dynamic_range_db
    lines = np.clip((env_db + settings.dynamic_range_db) * scale, 0, 255)
    x_lines = np.arange(n) * f + (f - 1) / 2
    x_px = np.arange(probe.width_px)
    idx = np.clip(np.searchsorted(x_lines, x_px) - 1, 0, n - 2)
    t = np.clip((x_px - x_lines[idx]) / f, 0, 1).astype(np.float32)
    img = lines[..., idx] * (1 - t) + lines[..., idx + 1] * t
    return np.rint(img).astype(np.uint8)


def _striations(muscle: np.ndarray, sig_r: float, rng: np.random.Generator) -> np.ndarray:
    """Muscle fibre texture: thin bright bands parallel to the skin, long laterally."""
    b, h, n = muscle.shape
    knots = 9  # lateral correlation ~ a quarter of the frame
    white = rng.standard_normal((b, h, knots), dtype=np.float32)
    coarse = gaussian_filter(white, (0, 1.5 * sig_r, 0))
    weights = _hat(np.linspace(0, 1, n), np.linspace(0, 1, knots)).astype(np.float32)
    bands = coarse @ weights.T
    bands /= bands.std() + 1e-6
    gain = 0.6 + 3.0 * np.clip(bands - 0.8, 0, None)
    return np.where(muscle, gain, np.float32(1.0))


def _reverberations(echo_re, echo_im, lung, re, im) -> None:
    """A-lines: the pleural echo repeated at 2x, 3x, 4x its depth; faint haze below it."""
    h = lung.shape[1]
    has = lung.any(axis=1)
    p = np.argmax(lung, axis=1)
    bi, ci = np.nonzero(has)
    pr = p[bi, ci]
    pleura = echo_re[bi, pr, ci]
    for k, gain in ((2, 0.35), (3, 0.15), (4, 0.07)):
        row = k * (pr + 1) - 1
        ok = row < h
        echo_re[bi[ok], row[ok], ci[ok]] += gain * pleura[ok]
    haze = np.zeros(lung.shape, np.float32)
    haze[bi, pr, ci] = np.abs(pleura)
    haze = np.maximum.accumulate(haze, axis=1) * lung
    haze *= np.exp(-np.arange(h, dtype=np.float32) / (0.6 * h))[None, :, None] * 0.06
    echo_re += haze * re
    echo_im += haze * im


_POOL = ThreadPoolExecutor(max_workers=os.cpu_count() or 1)


def label_frames(anatomy: Anatomy, probe: Probe, image_to_body: np.ndarray) -> np.ndarray:
    """Labels (N, H, L) along the L scanlines of every frame (frames in parallel threads:
    the heavy numpy and KD-tree work releases the GIL)."""
    out = np.empty((len(image_to_body), probe.height_px, probe.scanlines), np.uint8)

    def one(i: int) -> None:
        pts = frame_points(probe, image_to_body[i], anatomy)
        out[i] = anatomy.labels_at(pts.reshape(-1, 3)).reshape(out.shape[1:])

    list(_POOL.map(one, range(len(image_to_body))))
    return out
