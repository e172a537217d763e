"""B-mode image formation, per-frame masks and frame classes, from the anatomy in the plane.

The convolution model (Bamber and Dickinson 1980; Gao et al. 2009): each tissue is a field of
random scatterers (density and amplitude per tissue, a fibrous texture in muscle and fat),
interfaces add specular reflections (amplitude coefficient (Z2-Z1)/(Z2+Z1)) that fade as the
surface turns away from the beam, and every echo is weighted by what the sound has left after
each interface above (1 - r^2 each, both ways) and the round-trip attenuation exp(-alpha f d).
The field is convolved with the probe's point-spread function from pymust (``acoustics.py``),
envelope-detected, given electronic noise, time-gain compensation (eight slide controls, as on
a console) and log compression. Bone reflects and shadows; cartilage attenuates more than soft
tissue; the lung's surface reflects almost all and rings (A-lines) over a grainy haze.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft
from scipy.ndimage import binary_opening, gaussian_filter

from ribpath.vocabulary import FRAME_CLASSES, MASK_VALUES

from .acoustics import PSF, psf
from .anatomy import FAT, HEART, LIVER, LUNG, MUSCLE, SKIN, SOFT, SPINE, STERNUM, Anatomy
from .scan import Probe

# name: (impedance MRayl, attenuation dB/cm/MHz, speckle RMS relative to a full reflection;
# tissue speckle sits 25-40 dB below a strong specular echo). Impedances and attenuations are
# textbook values (Duck 1990; Szabo 2014); cartilage is hypoechoic and attenuates more.
TISSUE = {
    "gel": (1.46, 0.0, 0.0),
    "skin": (1.99, 1.2, 0.05),
    "fat": (1.38, 0.6, 0.010),
    "muscle": (1.68, 1.1, 0.018),
    "soft": (1.63, 0.7, 0.020),
    "lung": (0.0004, 40.0, 0.0),
    "heart": (1.60, 0.4, 0.008),
    "liver": (1.65, 0.5, 0.025),
    "bone": (7.0, 12.0, 0.02),
    "cartilage": (1.85, 1.5, 0.006),
}
PERICHONDRIUM = 0.12  # extra reflection at the cartilage's fibrous sheath
SURFACE_MM = 0.4  # interfaces are smoothed over this much to find which way they face
SPECULAR_POWER = 4.0  # reflection ~ cos(incidence)^4 ...
DIFFUSE = 0.15  # ... plus this share reflected whatever the angle (rough surfaces)
FIBRE_MM = (0.15, 3.0)  # septa: thin axially, long along the fibres
FIBRE_TILT_DEG = 5.0
NOISE_FLOOR = 2e-5  # electronic noise at ``Settings.noise`` = 1, relative to a full reflection
WORKERS = os.cpu_count() or 1
OVERSAMPLE = 2  # simulation rows per image row: the pulse is shorter than a pixel
TISSUE_SD_DB = 3.0  # echogenicity varies between subjects by about this much per tissue
TGC_DB_CM_MHZ = 1.0  # the console's nominal compensation (two-way, muscle) ...
TGC_MAX_DB = 40.0  # ... up to the receiver's gain range
CLASSES = FRAME_CLASSES
BAND_MM = 1.0  # bone mask: this thick a band along the top edge
PLEURA_GAP_MM = 5.0  # cartilage mask reaches the pleura when it lies this close below
MIN_CARTILAGE_MM2 = 8.0  # a frame shows cartilage when its mask is at least this large
MIN_BONE_MM = 3.0  # ... and bone when its surface spans at least this width


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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
    return z, a, s, np.array([list(TISSUE).index(n) for n in names])


IMPEDANCE, ATTENUATION, SCATTER, TISSUE_OF_LABEL = _tables()


@dataclass(frozen=True)
class Settings:
    """What a sonographer changes between sweeps: gain, dynamic range, TGC, frequency."""

    gain_db: float = 0.0
    dynamic_range_db: float = 60.0
    noise: float = 1.0
    frequency_mhz: float | None = None  # None: the probe's
    tgc_db: tuple[float, ...] = (0.0,) * 8  # slide controls, top to bottom of the frame
    tissue_db: tuple[float, ...] = (0.0,) * len(TISSUE)  # each tissue's echogenicity, this subject
    lung_haze: float = 0.01  # reverberation haze under the pleura, relative to its echo
    speckle_reduction_mm: float = 0.0  # the scanner's smoothing of the image (its SRI filter)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Settings:
        return cls(
            float(rng.uniform(-4, 4)),
            float(rng.uniform(50, 70)),
            float(rng.uniform(0.5, 2.0)),
            float(rng.choice([6.0, 7.0, 7.5, 8.5])),
            tuple(float(v) for v in rng.uniform(-3, 3, 8)),
            tuple(float(v) for v in rng.normal(0.0, TISSUE_SD_DB, len(TISSUE))),
            float(np.exp(rng.uniform(np.log(0.002), np.log(0.05)))),
            float(rng.uniform(0.0, 0.25)),
        )

    def tissue_gain(self) -> np.ndarray:
        """Scattering gain per label value: the subject's echogenicity of each tissue."""
        gain = 10.0 ** (np.asarray(self.tissue_db, np.float32) / 20.0)
        return gain[TISSUE_OF_LABEL]

    def tgc(self, depth_mm: np.ndarray, frequency_mhz: float) -> np.ndarray:
        """Gain (dB) at each depth: nominal attenuation compensation, the gain and the slides."""
        sliders = np.interp(depth_mm, np.linspace(depth_mm[0], depth_mm[-1], 8), self.tgc_db)
        nominal = 2 * frequency_mhz * TGC_DB_CM_MHZ * depth_mm / 10.0
        return (np.minimum(nominal, TGC_MAX_DB) + self.gain_db + sliders).astype(np.float32)

    def record(self) -> dict:
        """JSON-ready values (the sweep's classes table keeps them)."""
        return {
            "gain_db": self.gain_db,
            "dynamic_range_db": self.dynamic_range_db,
            "noise": self.noise,
            "frequency_mhz": self.frequency_mhz,
            "tgc_db": list(self.tgc_db),
            "tissue_db": dict(zip(TISSUE, self.tissue_db, strict=True)),
            "lung_haze": self.lung_haze,
            "speckle_reduction_mm": self.speckle_reduction_mm,
        }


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
    """8-bit B-mode frames (B, H, W) from label frames (B, H, L).

    The convolution model on a grid of W columns and ``OVERSAMPLE`` x H rows: echoes (speckle
    from each tissue's scatterers, specular reflections at interfaces) weighted by what the sound
    has left, convolved with the probe's PSF (axial pulse, depth-dependent lateral profile),
    envelope, noise, TGC and log compression, then averaged back to H rows."""
    b, h, _n = labels.shape
    w = probe.width_px
    dz, dx = probe.depth_mm / (h * OVERSAMPLE), probe.aperture_mm / w
    frequency = settings.frequency_mhz or probe.frequency_mhz
    kernel = psf(round(frequency, 1), probe.focus_mm, probe.depth_mm, dz, dx)
    peak = float(np.abs(kernel.axial).max() * kernel.lateral.max(axis=1).mean())
    echo, re, im = _echoes(labels, w, frequency, probe, settings, 1.0 / peak, rng)
    field = _convolve(echo, kernel)
    noise = np.float32(settings.noise * NOISE_FLOOR)
    field += noise * (re[:, ::-1] + 1j * im[:, ::-1])  # white, independent of the echo at a row
    env = np.abs(field).reshape(b, h, OVERSAMPLE, w).mean(axis=2)
    depth = (np.arange(h, dtype=np.float32) + 0.5) * probe.depth_mm / h
    env_db = 20 * np.log10(env + 1e-7) + settings.tgc(depth, frequency)[None, :, None]
    if settings.speckle_reduction_mm > 0:
        sr = settings.speckle_reduction_mm
        env_db = gaussian_filter(env_db, (0, sr / (OVERSAMPLE * dz), sr / dx))
    scale = 255.0 / settings.dynamic_range_db
    return np.rint(np.clip((env_db + settings.dynamic_range_db) * scale, 0, 255)).astype(np.uint8)


def _echoes(
    labels: np.ndarray,
    width: int,
    frequency: float,
    probe: Probe,
    settings: Settings,
    peak: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Complex echo field before the PSF (B, OVERSAMPLE x H, W) and the two normal draws of its
    speckle: scattering plus specular reflections, each weighted by the transmission through
    every interface above and the round-trip attenuation. What depends on the tissue alone is
    computed on the label grid and repeated; speckle and fibres are drawn on the fine grid."""
    _b, h, n = labels.shape
    f = width // n
    dz, dx = probe.depth_mm / h, probe.aperture_mm / n
    z, alpha = IMPEDANCE[labels], ATTENUATION[labels]
    scat = SCATTER[labels] * settings.tissue_gain()[labels]
    r = np.zeros_like(z)
    r[:, 1:] = (z[:, 1:] - z[:, :-1]) / (z[:, 1:] + z[:, :-1])
    cart = (labels >= 31) & (labels <= 50)
    entering = np.zeros_like(cart)
    entering[:, 1:] = cart[:, 1:] & ~cart[:, :-1]
    keep = 1.0 - r * r
    through = np.cumprod(keep, axis=1) / np.maximum(keep, 1e-6)  # interfaces above only
    loss_db = (2 * frequency * dz / 10.0) * (np.cumsum(alpha, axis=1) - alpha)
    amp = through * np.power(np.float32(10.0), -loss_db / 20.0)
    # specular: strongest where the interface faces the beam (a smooth surface reflects away
    # what meets it obliquely)
    smooth = gaussian_filter(z, (0, SURFACE_MM / dz, SURFACE_MM / dx))
    gz, gx = np.gradient(smooth, dz, dx, axis=(1, 2))
    facing = (np.abs(gz) / (np.hypot(gz, gx) + 1e-9)) ** SPECULAR_POWER
    spec = (r + np.sign(r) * PERICHONDRIUM * entering) * (DIFFUSE + (1 - DIFFUSE) * facing)

    def fine(a: np.ndarray) -> np.ndarray:
        return np.repeat(np.repeat(a, OVERSAMPLE, axis=1), f, axis=2)

    s = fine(amp * scat * np.float32(1 / np.sqrt(2)))
    fibrous = fine((labels == MUSCLE) | (labels == FAT))
    if fibrous.any():
        s = np.where(fibrous, s * _fibres(fibrous.shape, dz / OVERSAMPLE, dx / f, rng), s)
    re = rng.standard_normal(s.shape, dtype=np.float32)
    im = rng.standard_normal(s.shape, dtype=np.float32)
    echo = (s * re) + 1j * (s * im)
    echo[:, ::OVERSAMPLE] += np.repeat(amp * spec * np.float32(peak), f, axis=2)
    _lung(echo, fine(labels == LUNG), re, im, settings.lung_haze)
    return echo.astype(np.complex64, copy=False), re, im


def _fibres(shape: tuple[int, int, int], dz: float, dx: float, rng) -> np.ndarray:
    """Fibrous texture (B, R, W): bright septa along the muscle and fat layers, about
    skin-parallel with a slight tilt per frame, as a scattering gain. Drawn on a grid eight
    times coarser laterally (the septa are millimetres long) and interpolated."""
    b, rows, cols = shape
    coarse = max(2, cols // 8)
    white = rng.standard_normal((b, rows, coarse), dtype=np.float32)
    step = dx * cols / coarse
    field = gaussian_filter(white, (0, FIBRE_MM[0] / dz, FIBRE_MM[1] / step))
    field /= field.std(axis=(1, 2), keepdims=True) + 1e-6
    tilt = np.tan(np.deg2rad(rng.normal(0.0, FIBRE_TILT_DEG, b)))
    shift = np.rint(tilt[:, None] * (np.arange(coarse) - coarse / 2) * step / dz).astype(int)
    idx = np.clip(np.arange(rows)[None, :, None] + shift[:, None, :], 0, rows - 1)
    field = np.take_along_axis(field, idx, axis=1)
    weights = _hat(np.linspace(0, 1, cols), np.linspace(0, 1, coarse)).astype(np.float32)
    return 0.5 + 4.0 * np.clip(field @ weights.T - 0.8, 0, None)


def _lung(echo: np.ndarray, lung: np.ndarray, re: np.ndarray, im: np.ndarray, level: float) -> None:
    """Below the pleura: A-lines (the pleural echo again at 2x, 3x, 4x its depth) and a
    grainy reverberation haze that fades with depth."""
    rows = lung.shape[1]
    has = lung.any(axis=1)
    p = np.argmax(lung, axis=1)
    bi, ci = np.nonzero(has)
    pr = p[bi, ci]
    pleura = np.abs(echo[bi, pr, ci])
    for k, gain in ((2, 0.3), (3, 0.12), (4, 0.05)):
        row = k * (pr + 1) - 1
        ok = row < rows
        echo[bi[ok], row[ok], ci[ok]] += gain * pleura[ok]
    haze = np.zeros(lung.shape, np.float32)
    haze[bi, pr, ci] = pleura
    haze = np.maximum.accumulate(haze, axis=1) * lung
    below = np.arange(rows, dtype=np.float32)[None, :, None] - p[:, None, :]
    haze *= np.exp(-np.maximum(below, 0) / (0.3 * rows)) * np.float32(level)
    echo += haze * (im + 1j * re)  # the speckle draws, swapped: lung has no speckle of its own


def _convolve(echo: np.ndarray, kernel: PSF) -> np.ndarray:
    """Echo field (B, R, W) convolved with the PSF: the axial pulse along depth, then per row
    the lateral profile of its depth (profiles interpolated between the PSF's bands)."""
    _b, rows, cols = echo.shape
    ka = kernel.axial
    na = rows + len(ka) - 1
    spec = sfft.fft(echo, n=na, axis=1, workers=WORKERS)
    spec *= sfft.fft(ka, n=na)[None, :, None]
    out = sfft.ifft(spec, axis=1, workers=WORKERS)[:, len(ka) // 2 : len(ka) // 2 + rows]
    kl = kernel.lateral
    nl = cols + kl.shape[1] - 1
    bands = sfft.fft(kl, n=nl, axis=1).astype(np.complex64)  # (bands, nl)
    depth = (np.arange(rows) + 0.5) * kernel.dz
    pos = np.interp(depth, kernel.depths, np.arange(len(kernel.depths)))
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, len(kernel.depths) - 1)
    t = (pos - lo)[:, None]
    transfer = bands[lo] * (1 - t) + bands[hi] * t  # (rows, nl)
    spec = sfft.fft(out, n=nl, axis=2, workers=WORKERS)
    spec *= transfer[None]
    half = kl.shape[1] // 2
    return sfft.ifft(spec, axis=2, workers=WORKERS)[:, :, half : half + cols]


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
